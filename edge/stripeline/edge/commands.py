"""The edge part's commands for the `stripeline` tree: word -> (summary, modules registering it). No imports."""

COMMANDS = {
    "replay": ("reconstruct a laser scan recording: parts, height map, cloud, STL", ("stripeline.edge.laser.cli",)),
    "bench": ("benchmarks of one area (figures, not assertions)", ("stripeline.edge.laser.cli",)),
    "edge": ("the edge daemon", ("stripeline.edge.daemon.cli",)),
    "record": ("save a live session as a scan recording (replay it with the same pipeline)",
               ("stripeline.edge.daemon.cli",)),
    "devices": ("list cameras and USB serial adapters (which looks like the MCU)", ("stripeline.edge.devices",)),
    "calibrate": ("calibrate the station: camera, laser plane, motion, belt; check a file",
                  ("stripeline.edge.calib.cli",)),
    "oneshot": ("one-shot colour-stripe reconstruction (paper 000) and its steps", ("stripeline.edge.oneshot.cli",)),
    "train": ("train the ONNX part classifier", ("stripeline.edge.learn.cli",)),
    "store": ("the station's part store: list and export its history (read-only)", ("stripeline.edge.store_cli",)),
    "mcu": ("talk to the conveyor MCU over its serial link", ("stripeline.edge.link.cli",)),
}

"""The daemon's ports are what its real collaborators offer: each protocol checked against its implementation
(nothing else checks them: the daemon calls its collaborators without probing them)."""

import numpy as np

from stripeline.edge.camera.rendered import RenderedSource
from stripeline.edge.camera.replay import RecordingSource
from stripeline.edge.daemon.link_adapter import McuAdapter
from stripeline.edge.daemon.pipeline import LaserPipeline
from stripeline.edge.daemon.ports import Camera, Mcu, PartSink, Pipeline, Recorder, Store
from stripeline.edge.calibration import Calibration
from stripeline.edge.publish import PartPublisher
from stripeline.edge.recording import RecordingWriter
from stripeline.edge.store import PartStore
from stripeline.sim.laser_scene import paper_calibration


def test_the_real_collaborators_fit_the_daemons_ports(tmp_path):
    calibration = paper_calibration(image_size=(376, 240), mm_per_px=0.42)
    assert isinstance(LaserPipeline(Calibration.from_dict(calibration)), Pipeline)
    with RecordingWriter(tmp_path / "rec", calibration) as writer:
        assert isinstance(writer, Recorder)
        writer.write(np.zeros((240, 376), np.uint8), 0, 0)
    assert isinstance(RecordingSource(tmp_path / "rec"), Camera)
    assert isinstance(RenderedSource(lambda position, parts: np.zeros((2, 2), np.float32)), Camera)
    with PartStore(tmp_path / "p.sqlite", "ports1") as store:
        assert isinstance(store, Store)
    # method-only protocols can be checked on the class itself
    assert issubclass(PartPublisher, PartSink)
    assert issubclass(McuAdapter, Mcu)

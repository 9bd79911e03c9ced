"""Camera sources behind one interface: an OpenCV device, a scan recording, a camera process's stream, the live
renderer (see base.py)."""

from .base import CameraError, CameraSource, Frame

__all__ = ["CameraError", "CameraSource", "Frame", "open_colour_source", "open_source"]


def open_source(camera: dict) -> CameraSource:
    """Build the source a station config's [camera] table names (the renderer is built by the demo itself,
    which hands it to the station)."""
    kind = camera.get("source", "renderer")
    if kind == "device":
        from .device import DeviceSource
        return DeviceSource.from_config(camera)
    if kind == "recording":
        from .replay import RecordingSource
        return RecordingSource(camera["path"], pace=camera.get("pace", "realtime"))
    if kind == "stream":
        return _stream(camera, "camera")
    if kind == "renderer":
        raise CameraError("camera source 'renderer' draws the simulated plant's parts: it runs inside "
                          "`stripeline demo`; for `edge run` use source = \"device\", \"recording\" or \"stream\"")
    raise CameraError(f"unknown camera source {kind!r}; use device, recording, stream or renderer")


def _stream(table: dict, name: str) -> CameraSource:
    """A camera process's stream socket (stream.py) at the table's `path`."""
    from .stream import StreamSource
    if not table.get("path"):
        raise CameraError(f"{name}.source = \"stream\" needs {name}.path: the camera process's socket")
    return StreamSource(table["path"], hardware_triggered=bool(table.get("hardware_triggered", True)))


def open_colour_source(colour: dict) -> CameraSource:
    """The colour head's camera from a station config's [colour] table: the same sources, frames in colour
    (H x W x 3 uint8 RGB). The renderer is the demo's own (it hands it to the station)."""
    kind = colour.get("source", "renderer")
    if kind == "device":
        from .device import DeviceSource
        if not colour.get("hardware_triggered", True):
            # its k-th frame is paired with the k-th CAPTURE: a free-running camera's frames would not be the shots
            raise CameraError("colour.hardware_triggered = false: the colour head's camera must be triggered by the "
                              "MCU's CAPTURE output (pin P1.5, docs/firmware.md); wire it and set it true")
        return DeviceSource.from_config({**colour, "hardware_triggered": True}, colour=True)
    if kind == "recording":
        from .replay import ColourRecordingSource
        return ColourRecordingSource(colour["path"], pace=colour.get("pace", "realtime"))
    if kind == "stream":
        if not colour.get("hardware_triggered", True):
            raise CameraError("colour.hardware_triggered = false: the colour head's shots are paired by their CAPTURE "
                              "count; a stream's camera must be triggered by the MCU's CAPTURE output")
        return _stream(colour, "colour")
    if kind == "renderer":
        raise CameraError("colour source 'renderer' draws the simulated plant's parts: it runs inside "
                          "`stripeline demo`; for `edge run` use source = \"device\", \"recording\" or \"stream\"")
    raise CameraError(f"unknown colour camera source {kind!r}; use device, recording, stream or renderer")

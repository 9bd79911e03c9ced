"""A scan recording as a camera: frames with their logged encoder counts, at the recording's pace or flat out."""

from __future__ import annotations

import threading
import time

from ..recording import Recording
from .base import CameraError, CameraSource, Frame


class RecordingSource(CameraSource):
    def __init__(self, path, pace: str = "realtime") -> None:
        if pace not in ("realtime", "fast"):
            raise CameraError(f"recording pace must be 'realtime' or 'fast', got {pace!r}")
        self.recording = Recording(path)
        self.pace = pace
        self.live = pace == "realtime"   # read flat out, the recording waits for processing: nothing is lost
        self.info = {"source": "recording", "path": str(path), "frames": len(self.recording), "pace": pace}
        self.warnings = []

    def frames(self, stop: threading.Event):
        start_wall = time.monotonic()
        t0 = self.recording.records[0].t_us
        for position, record in enumerate(self.recording.records):
            if stop.is_set():
                return
            if self.pace == "realtime":
                # sleep to the frame's own time so a replay loads the pipeline as the live station did
                delay = (record.t_us - t0) / 1e6 - (time.monotonic() - start_wall)
                if delay > 0 and stop.wait(delay):
                    return
            yield Frame(self.recording.load_frame(position), record.t_us, record.index, record.encoder)

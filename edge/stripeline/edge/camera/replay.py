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
        self.info = {"source": "recording", "path": str(path), "frames": len(self.recording), "pace": pace,
                     "format": "stack" if self.recording.stack is not None else "files"}
        self.warnings = list(self.recording.warnings)     # e.g. a stack cut short by a crash: its complete frames

    def frames(self, stop: threading.Event):
        start_wall = time.monotonic()
        t0 = self.recording.records[0].t_us
        if self.recording.colour_records:    # the colour shots' clock too: both heads replay in step
            t0 = min(t0, self.recording.colour_records[0].t_us)
        for position, record in enumerate(self.recording.records):
            if stop.is_set():
                return
            if self.pace == "realtime":
                # sleep to the frame's own time so a replay loads the pipeline as the live station did
                delay = (record.t_us - t0) / 1e6 - (time.monotonic() - start_wall)
                if delay > 0 and stop.wait(delay):
                    return
            yield Frame(self.recording.load_frame(position), record.t_us, record.index, record.encoder)


class ColourRecordingSource(CameraSource):
    """A recording's colour shots (colour.csv) as the colour head's camera: each frame carries its CAPTURE count,
    paced on the same clock as the recording's laser frames (realtime) or flat out."""

    def __init__(self, path, pace: str = "realtime") -> None:
        if pace not in ("realtime", "fast"):
            raise CameraError(f"recording pace must be 'realtime' or 'fast', got {pace!r}")
        self.recording = Recording(path)
        if not self.recording.colour_records:
            raise CameraError(f"{path}: the recording has no colour shots (colour.csv); record with a colour head "
                              f"fitted, or remove [colour] from the station config")
        self.pace = pace
        self.live = pace == "realtime"
        self.info = {"source": "recording", "path": str(path), "shots": len(self.recording.colour_records),
                     "pace": pace}
        self.warnings = []

    def frames(self, stop: threading.Event):
        start_wall = time.monotonic()
        # the laser frames' clock: both heads replay in step
        t0 = min(self.recording.records[0].t_us, self.recording.colour_records[0].t_us)
        for position, record in enumerate(self.recording.colour_records):
            if stop.is_set():
                return
            if self.pace == "realtime":
                delay = (record.t_us - t0) / 1e6 - (time.monotonic() - start_wall)
                if delay > 0 and stop.wait(delay):
                    return
            yield Frame(self.recording.load_colour(position), record.t_us, record.index, record.encoder)

"""The capture thread's job: frames from the camera into the bounded processing queue, overflow counted."""

from __future__ import annotations

import logging
import queue
import threading
import time

from ..camera.base import Frame
from ..errors import StripelineError
from .faults import Faults
from .health import Counters
from .ports import Camera

log = logging.getLogger(__name__)


class Capture:
    """`run(stop)` takes frames until the camera runs out or `stop` is set, then queues None: the end
    marker after which processing finishes what was captured."""

    def __init__(self, source: Camera, queue_frames: int, counters: Counters, faults: Faults) -> None:
        self.source = source
        self.frames: queue.Queue[Frame | None] = queue.Queue(maxsize=queue_frames)
        self.counters = counters
        self.faults = faults
        # a source that is not live (a recording read flat out) waits for room instead of dropping
        self.live = bool(getattr(source, "live", True))

    def _put_waiting(self, frame: Frame, stop: threading.Event) -> None:
        """Wait for room in the queue, but not past `stop` (a frame given up then is counted as dropped)."""
        while True:
            try:
                self.frames.put(frame, timeout=0.1)
                return
            except queue.Full:
                if stop.is_set():
                    self.counters.dropped_capture += 1
                    return

    def run(self, stop: threading.Event) -> None:
        try:
            for frame in self.source.frames(stop):
                frame.received_us = time.monotonic_ns() // 1000
                self.counters.frames_captured += 1
                self.counters.cpu_capture_s = time.thread_time()
                if not self.live:
                    self._put_waiting(frame, stop)
                    continue
                try:
                    self.frames.put_nowait(frame)
                except queue.Full:
                    # processing is behind: drop here, visibly, rather than queue without bound
                    self.counters.dropped_capture += 1
        except StripelineError as exc:
            self.faults.add(f"camera: {exc}")
            log.error("camera stopped: %s", exc)
        finally:
            self.frames.put(None)

"""The capture thread's job: frames from the camera into the bounded processing queue, overflow counted."""

from __future__ import annotations

import logging
import queue
import threading
import time

from ..camera.base import Frame
from ..errors import StripelineError
from .health import Counters, Faults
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

    def run(self, stop: threading.Event) -> None:
        try:
            for frame in self.source.frames(stop):
                frame.received_us = time.monotonic_ns() // 1000
                self.counters.frames_captured += 1
                self.counters.cpu_capture_s = time.thread_time()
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

"""The live renderer as a camera: each trigger pulse from the plant 'exposes' a frame of where the parts really are."""

from __future__ import annotations

import queue
import threading
import time
from typing import Callable

import numpy as np

from .base import CameraSource, Frame


class RenderedSource(CameraSource):
    """`trigger(index, belt_position_mm, parts)` is called from the plant's thread on each camera trigger pulse;
    it only queues the exposure (the plant must not wait for rendering), and frames() renders in the capture
    thread. A full queue is a camera that cannot keep up with its trigger: counted in `dropped`, never silent.
    Frames carry only the trigger index, like a hardware-triggered camera; the encoder count comes from the MCU.
    """

    hardware_triggered = True

    def __init__(self, render: Callable[[float, list], np.ndarray], queue_size: int = 32,
                 block: bool = False) -> None:
        self.render = render
        # block=True: a simulation that need not keep real time waits for the camera instead of losing frames
        self.block = block
        self._exposures: queue.Queue = queue.Queue(maxsize=queue_size)
        self.dropped = 0
        self._inflight = 0      # an exposure being rendered or handed over
        self.info = {"source": "renderer", "hardware_triggered": True}
        self.warnings = []

    def trigger(self, index: int, belt_position_mm: float, parts: list) -> None:
        item = (int(index), float(belt_position_mm), parts, time.monotonic_ns() // 1000)
        try:
            if self.block:
                self._exposures.put(item, timeout=5.0)
            else:
                self._exposures.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    @property
    def backlog(self) -> int:
        return self._exposures.qsize() + self._inflight

    def frames(self, stop: threading.Event):
        while not stop.is_set():
            try:
                index, position, parts, t_us = self._exposures.get(timeout=0.1)
            except queue.Empty:
                continue
            self._inflight = 1
            yield Frame(self.render(position, parts), t_us, index)
            self._inflight = 0

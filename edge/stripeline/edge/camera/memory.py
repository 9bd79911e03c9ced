"""Frames already in memory as a camera (the capacity bench, tests): no decoding, no pacing."""

from __future__ import annotations

import threading

import numpy as np

from .base import CameraError, CameraSource, Frame


class MemorySource(CameraSource):
    """`frames`: (image, t_us, encoder) triples in exposure order; each is handed over as it is."""

    def __init__(self, frames) -> None:
        self._frames = list(frames)
        if not self._frames:
            raise CameraError("an in-memory source needs at least one frame")
        for image, _, _ in self._frames:
            if not isinstance(image, np.ndarray) or image.ndim != 2:
                raise CameraError("in-memory frames must be 2-D arrays (the laser's channel)")
        self.info = {"source": "memory", "frames": len(self._frames)}
        self.warnings = []

    def frames(self, stop: threading.Event):
        for index, (image, t_us, encoder) in enumerate(self._frames):
            if stop.is_set():
                return
            yield Frame(image, int(t_us), index, int(encoder))

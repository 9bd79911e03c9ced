"""The camera interface every source implements, and the frame it hands over."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from ..errors import StripelineError


class CameraError(StripelineError):
    """A camera cannot be opened or read; the message says which and what to try."""


@dataclass
class Frame:
    image: np.ndarray          # 2-D, the laser's channel
    t_us: int                  # capture time, microseconds on the station's monotonic clock
    index: int                 # the source's own frame counter (a hardware-triggered camera counts triggers)
    encoder: int | None = None # known only when the source knows it (a recording); else paired by the daemon
    received_us: int = 0       # when the daemon took it (monotonic): latency is measured from here


class CameraSource:
    """Yields frames until exhausted or `stop` is set. `info` says what the source is and what it really
    applied (exposure and gain read back); `warnings` lists settings the driver ignored."""

    hardware_triggered = False
    info: dict
    warnings: list

    def frames(self, stop: threading.Event):
        raise NotImplementedError

    @property
    def backlog(self) -> int:
        """Exposures taken but not yet handed over (0 for sources that have no queue of their own)."""
        return 0

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""The base every camera source builds on (the daemon's Camera port, with its defaults), and the frame it hands over."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Iterator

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
    """The base of the sources: yields frames until exhausted or `stop` is set. `info` says what the source
    is and what it really applied (exposure and gain read back); `warnings` lists settings the driver
    ignored. The defaults are a source with no queue of its own and nothing to release."""

    hardware_triggered = False
    live = True          # a live source cannot wait: a full queue drops; a recording read flat out can
    dropped = 0          # exposures the source lost itself (a queue of its own that overflowed)
    info: dict
    warnings: list[str]

    def frames(self, stop: threading.Event) -> Iterator[Frame]:
        raise NotImplementedError

    @property
    def backlog(self) -> int:
        """Exposures taken but not yet handed over."""
        return 0

    def close(self) -> None:
        pass

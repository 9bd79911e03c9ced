"""The heartbeat to the MCU, on its own thread: without one for HB_TIMEOUT_MS the MCU stops the motor."""

from __future__ import annotations

import threading
import time

from stripeline.proto import uart as P
from .transport import Transport

HEARTBEAT_FRAME = P.encode_command(P.CMD_HEARTBEAT, 0)


class Heartbeat:
    """Sends a heartbeat every `period_s` while `enabled` and the link is `up`. Its own thread, so that no
    command's retries can starve the MCU's failsafe."""

    def __init__(self, transport: Transport, period_s: float, up: threading.Event, enabled: bool = True) -> None:
        self.enabled = enabled
        self._transport = transport
        self._period_s = period_s
        self._up = up

    def beat(self) -> None:
        """One heartbeat frame, not waited for (seq 0: it never disturbs a command's retries, and a lost one
        is replaced by the next; any valid frame, retries included, also counts)."""
        self._transport.write(HEARTBEAT_FRAME)

    def run(self, stop: threading.Event) -> None:
        while not stop.wait(self._period_s / 2):
            # any frame counts as a heartbeat: skip it when a command went out recently (a
            # heartbeat landing while the MCU answers a command would only be dropped)
            if self.enabled and self._up.is_set() and \
                    time.monotonic() - self._transport.last_write >= self._period_s:
                self.beat()

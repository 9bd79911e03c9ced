"""The MCU's counts and times made continuous: encoder counts across resets, 16-bit event times against uptime."""

from __future__ import annotations

import threading

from stripeline.proto import uart as P
from .events import McuReset


class CountClock:
    """Edge counts are the MCU's plus `offset`, the counts of its earlier lives; a reset shows as the status
    uptime going back (not as the BOOT event: copies and replays of that one can arrive at any time)."""

    def __init__(self) -> None:
        self.offset = 0
        self.resets = 0
        self._last_raw_count = 0
        self._uptime_ms: int | None = None
        self._lock = threading.Lock()

    def start(self, uptime_ms: int) -> None:
        with self._lock:
            self._uptime_ms = uptime_ms

    def note_status(self, st: P.Status) -> McuReset | None:
        """Take in a status frame; returns the reset it shows, if it shows one."""
        with self._lock:
            reset = None
            if self._uptime_ms is not None and st.uptime_ms + 50 < self._uptime_ms:
                self.offset += self._last_raw_count
                self._last_raw_count = 0
                self.resets += 1
                reset = McuReset(self.offset, self._uptime_ms)
            self._uptime_ms = st.uptime_ms
            if st.count >= self._last_raw_count or st.uptime_ms < 1000:
                self._last_raw_count = st.count
        return reset

    def edge_count(self, mcu_count: int) -> int:
        return mcu_count + self.offset

    def mcu_count(self, edge_count: int) -> int:
        return edge_count - self.offset

    def unwrap_ms(self, ms16: int) -> int:
        """An event's 16-bit MCU milliseconds as uptime: the one nearest the last status's uptime."""
        ref = self._uptime_ms or 0
        delta = (ms16 - ref) & 0xFFFF
        if delta >= 0x8000:
            delta -= 0x10000
        return ref + delta

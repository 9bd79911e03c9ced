"""The MCU's counts and times made continuous: u32 counts and uptime unwrapped, resets bridged, 16-bit times."""

from __future__ import annotations

import threading

from stripeline.proto import uart as P
from .events import McuReset

U32 = 1 << 32
# A status whose uptime is this little behind the last one is a late one, not a restart.
UPTIME_JITTER_MS = 50
# Counts are unwrapped against the newest status count: a count within half the u32 range of it is the
# nearest one (the MCU sends nothing older than REJECT_MAX_AHEAD counts).
HALF = 1 << 31


def _signed32(x: int) -> int:
    x &= U32 - 1
    return x - U32 if x >= HALF else x


class CountClock:
    """Edge counts are 64-bit and never go back: the MCU's u32 count unwrapped (its 2^32 wrap is a wrap, not a
    jump back) plus `offset`, which makes each new life's first status count continue the old life's last. A reset shows as the status uptime going back
    (not as the BOOT event: copies and replays of that one can arrive at any time); the u32 uptime's own wrap
    (49.7 days) is told apart by the uptime moving forward modulo 2^32 with the count moving on too."""

    def __init__(self) -> None:
        self.offset = 0
        self.resets = 0
        self.count_wraps = 0
        self.uptime_wraps = 0
        self._count64 = 0                      # this life's count at the newest status, unwrapped
        self._count32 = 0                      # ... as the MCU sent it
        self._uptime64: int | None = None      # this life's uptime at the newest status, unwrapped (ms)
        self._uptime32 = 0
        self._lock = threading.Lock()

    def start(self, st: P.Status) -> None:
        """The first status of a link session: counts and uptime are taken as they are."""
        with self._lock:
            self._uptime64 = self._uptime32 = st.uptime_ms
            self._count64 = self._count32 = st.count

    def note_status(self, st: P.Status) -> McuReset | None:
        """Take in a status frame; returns the reset it shows, if it shows one."""
        with self._lock:
            if self._uptime64 is None:
                self._uptime64 = self._uptime32 = st.uptime_ms
                self._count64 = self._count32 = st.count
                return None
            forward = (st.uptime_ms - self._uptime32) % U32
            count_step = _signed32(st.count - self._count32)
            reset = None
            if forward >= HALF and U32 - forward < UPTIME_JITTER_MS:
                return None
            # the uptime went back: a new life; or it went over 2^32 (forward mod 2^32): the same life running
            # on, unless the count went back with it (a restart just then)
            if forward >= HALF or (st.uptime_ms < self._uptime32 and count_step < 0):
                # back: a new life. Its counts continue from this life's last one: its first count is taken as
                # the last one of the old life (a firmware need not start at 0: the soak's starts near the wrap)
                self.offset += self._count64 - st.count
                self.resets += 1
                reset = McuReset(self.offset, self._uptime64)
                self._uptime64 = self._uptime32 = st.uptime_ms
                self._count64 = self._count32 = st.count
                return reset
            if st.uptime_ms < self._uptime32:
                self.uptime_wraps += 1
            self._uptime64 += forward
            self._uptime32 = st.uptime_ms
            if count_step >= 0:                # (a count never goes back within a life)
                if st.count < self._count32:
                    self.count_wraps += 1
                self._count64 += count_step
                self._count32 = st.count
        return reset

    def edge_count(self, mcu_count: int) -> int:
        """An MCU u32 count (an event's, a trigger's, a status's) as the edge's continuous 64-bit count."""
        with self._lock:
            return self.offset + self._count64 + _signed32(mcu_count - self._count32)

    def mcu_count(self, edge_count: int) -> int:
        """An edge count as the MCU's u32 count (for a reject schedule)."""
        with self._lock:
            return (edge_count - self.offset) % U32

    @property
    def uptime_ms(self) -> int:
        """This life's uptime at the newest status, unwrapped (ms)."""
        return self._uptime64 or 0

    def unwrap_ms(self, ms16: int) -> int:
        """An event's 16-bit MCU milliseconds as uptime: the one nearest the last status's uptime."""
        ref = self._uptime64 or 0
        delta = (ms16 - ref) & 0xFFFF
        if delta >= 0x8000:
            delta -= 0x10000
        return ref + delta

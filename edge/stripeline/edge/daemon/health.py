"""A running station's health: its counters, and the belt's speed and newest count (the fault list is faults.py)."""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass


@dataclass
class Counters:
    """Health counters: published in status, shown on the dashboards. Nothing is dropped without a count."""
    frames_captured: int = 0
    dropped_capture: int = 0       # frames the camera or capture stage lost (processing queue full, trigger overrun)
    dropped_processing: int = 0    # frames processing discarded (no encoder count for them, pipeline error)
    trigger_gaps: int = 0
    triggers_inferred: int = 0   # lost trigger reports whose counts were inferred from their neighbours
    triggers_estimated: int = 0  # late trigger reports whose frames took the MCU's schedule's count
    serial_errors: int = 0         # the MCU link's line errors, both ends (set from the MCU's status)
    frames_processed: int = 0
    parts: int = 0
    rejects_scheduled: int = 0
    empty_windows: int = 0         # windows the inspection found no part in (each published as not measured)
    parts_not_measured: int = 0    # parts published with a `not_measured` reason instead of measurements
    rejects_late: int = 0          # a failing part cut too late for its reject count: raise reject_offset
    max_latency_ms: float = 0.0    # frame that closed a part's window -> part stored and handed to Zenoh
    last_latency_ms: float = 0.0
    cpu_processing_s: float = 0.0  # CPU time of the processing thread (pipeline, store, cut)
    cpu_capture_s: float = 0.0     # CPU time of the capture thread (camera read/decode; the renderer in the demo)
    rss_mib: float = 0.0           # the daemon process's resident memory, MiB (edge-memory thread, every MEMORY_EVERY_S)
    memory_trimmed: int = 0        # times glibc gave free heap pages back (memory.trim) in that thread
    memory_trim_max_ms: float = 0.0   # the longest such trim (the arenas are locked meanwhile, one at a time)


class Belt:
    """The belt's speed over the last second and its newest encoder count, from the MCU's counts. With no
    count noted for STALE_S (wall time) the speed is unknown and shown as 0: a silent MCU must not leave
    the last speed on the dashboard.

    Counts come with one of two clocks: the MCU's own (status telemetry, `note_mcu`) or this host's arrival
    time (trigger and capture reports, `note`). The two are never mixed in one slope: when the host and the
    MCU run at different rates (an emulated MCU behind real time, a loaded host) a mixed slope reads nonsense.
    The MCU's clock is preferred, being the one the counts were taken with; the host's is the fallback for
    stations whose MCU sends no timed counts (recordings, free-running cameras)."""

    WINDOW_S = 1.0
    STALE_S = 2.0

    def __init__(self, mm_per_count: float) -> None:
        self.mm_per_count = mm_per_count
        self._host: collections.deque[tuple[float, int]] = collections.deque(maxlen=64)   # (host s, count)
        self._mcu: collections.deque[tuple[float, int]] = collections.deque(maxlen=64)    # (MCU s, count)
        self._encoder = 0
        self._noted = 0.0              # monotonic s of the newest note of either kind
        self._mcu_noted = 0.0          # monotonic s of the newest MCU-timed note
        self._lock = threading.Lock()

    def note(self, t_s: float, count: int) -> None:
        """A count as this host saw it arrive (t_s: this host's monotonic seconds)."""
        with self._lock:
            self._noted = time.monotonic()
            self._add(self._host, t_s, count)

    def note_mcu(self, t_s: float, count: int) -> None:
        """A count with the MCU's own timestamp (t_s: the MCU's clock in seconds)."""
        with self._lock:
            self._noted = self._mcu_noted = time.monotonic()
            if self._mcu and t_s < self._mcu[-1][0]:
                self._mcu.clear()      # the MCU's clock went back: it restarted (or wrapped); a new slope
            self._add(self._mcu, t_s, count)

    def _add(self, points: collections.deque, t_s: float, count: int) -> None:
        if not points or t_s > points[-1][0]:
            points.append((t_s, int(count)))
        self._encoder = max(self._encoder, int(count))

    @property
    def encoder(self) -> int:
        """The newest count the MCU reported (the belt never runs backwards)."""
        return self._encoder

    @property
    def speed_mm_s(self) -> float:
        now = time.monotonic()
        with self._lock:
            if now - self._noted > self.STALE_S:
                return 0.0
            fresh_mcu = now - self._mcu_noted <= self.STALE_S
            points = self._mcu if fresh_mcu and len(self._mcu) >= 2 else self._host
            pts = [p for p in points if p[0] >= points[-1][0] - self.WINDOW_S] if points else []
        if len(pts) < 2 or pts[-1][0] <= pts[0][0]:
            return 0.0
        return (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0]) * self.mm_per_count

"""A running station's health: its counters, its fault list, and the belt's speed and newest count."""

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


class Faults:
    """What is wrong, as text for the dashboard: each distinct fault once, the newest `keep` of them (a fault
    naming a part or a count is distinct each time, so the list would grow for ever). Thread-safe: the
    capture, processing, MCU and command threads all add to it."""

    def __init__(self, keep: int = 32) -> None:
        self._texts: collections.deque[str] = collections.deque(maxlen=keep)
        self._lock = threading.Lock()

    def add(self, text: str) -> bool:
        """Note a fault; True if it is not already listed."""
        with self._lock:
            if text in self._texts:
                return False
            self._texts.append(text)
            return True

    def clear(self) -> None:
        with self._lock:
            self._texts.clear()

    def __iter__(self):
        with self._lock:
            return iter(list(self._texts))


class Belt:
    """The belt's speed over the last second and its newest encoder count, from the MCU's counts. With no
    count noted for STALE_S (wall time) the speed is unknown and shown as 0: a silent MCU must not leave
    the last speed on the dashboard."""

    WINDOW_S = 1.0
    STALE_S = 2.0

    def __init__(self, mm_per_count: float) -> None:
        self.mm_per_count = mm_per_count
        self._points: collections.deque[tuple[float, int]] = collections.deque(maxlen=64)   # (t_s, count)
        self._encoder = 0
        self._noted = 0.0              # monotonic s of the newest note
        self._lock = threading.Lock()

    def note(self, t_s: float, count: int) -> None:
        with self._lock:
            self._noted = time.monotonic()
            if not self._points or t_s > self._points[-1][0]:
                self._points.append((t_s, int(count)))
            self._encoder = max(self._encoder, int(count))

    @property
    def encoder(self) -> int:
        """The newest count the MCU reported (the belt never runs backwards)."""
        return self._encoder

    @property
    def speed_mm_s(self) -> float:
        with self._lock:
            pts = [p for p in self._points if p[0] >= self._points[-1][0] - self.WINDOW_S] if self._points else []
        if len(pts) < 2 or pts[-1][0] <= pts[0][0] or time.monotonic() - self._noted > self.STALE_S:
            return 0.0
        return (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0]) * self.mm_per_count

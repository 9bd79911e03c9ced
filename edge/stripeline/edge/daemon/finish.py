"""Finishing a part: cut its window, complete its record, schedule its reject, store it, then publish it."""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .health import Belt, Counters, Faults
from .ports import Mcu, PartSink, Pipeline, Store
from .tracker import PartWindow


@dataclass
class PartResult:
    window: PartWindow
    record: dict          # as stored and published
    latency_ms: float     # the frame that closed the window -> stored (0 for windows cut at a recording's end)
    reject_at: int | None


OnPart = Callable[[PartResult], None]


class PartFinisher:
    """`finish(window, closed_t_us)` measures every part the laser saw in the window. A failing part is
    rejected at its own centre plus `reject_offset` (several parts may share one gate window), unless that
    count has passed (`rejects_late`, and a fault says what to change). `publisher`, `mcu`, `on_part` are
    None when absent (no Zenoh in a test, no MCU in a replay); `results` keeps the newest `keep` results."""

    def __init__(self, pipeline: Pipeline, store: Store, publisher: PartSink | None, mcu: Mcu | None,
                 reject_offset: int, counters: Counters, faults: Faults, belt: Belt,
                 on_part: OnPart | None = None, keep: int = 1000) -> None:
        self.pipeline = pipeline
        self.store = store
        self.publisher = publisher
        self.mcu = mcu
        self.reject_offset = reject_offset
        self.counters = counters
        self.faults = faults
        self.belt = belt
        self.on_part = on_part
        self.results: collections.deque[PartResult] = collections.deque(maxlen=keep)

    def finish(self, window: PartWindow, closed_t_us: int | None) -> None:
        cuts = self.pipeline.cut(window.start, window.end)
        if not cuts:
            # the gates saw something the laser did not (below the height threshold): not a part
            self.counters.empty_windows += 1
            return
        for measurements, patch, hm_meta in cuts:
            self._finish_one(window, measurements, patch, hm_meta, closed_t_us)

    def _finish_one(self, window: PartWindow, measurements: dict, patch: np.ndarray, hm_meta: dict,
                    closed_t_us: int | None) -> None:
        measurements = dict(measurements)
        measurements.update(encoder_start=window.start, encoder_end=window.end,
                            gate_in=window.gate_in, gate_out=window.gate_out)
        reject_at = None
        if measurements.get("decision") != "pass":
            centre = int(measurements.get("centre_count", window.centre))
            reject_at = centre + self.reject_offset
            measurements["reject_at"] = reject_at
        stored = self.store.add(measurements, patch, hm_meta)      # stored before it is published
        if self.publisher is not None:
            self.publisher.notify()
        latency_ms = 0.0
        if closed_t_us is not None:
            latency_ms = (time.monotonic_ns() // 1000 - closed_t_us) / 1000.0
        c = self.counters
        c.parts += 1
        c.last_latency_ms = latency_ms
        c.max_latency_ms = max(c.max_latency_ms, latency_ms)
        if reject_at is not None and self.mcu is not None:
            if self.belt.encoder >= reject_at:
                c.rejects_late += 1
                self.faults.add(f"reject for part {stored.part_id} too late (count {reject_at} already passed); "
                                f"increase mcu.reject_offset or move the diverter downstream")
            else:
                self.mcu.schedule_reject(reject_at)
                c.rejects_scheduled += 1
        result = PartResult(window, stored.record, latency_ms, reject_at)
        self.results.append(result)
        if self.on_part is not None:
            self.on_part(result)

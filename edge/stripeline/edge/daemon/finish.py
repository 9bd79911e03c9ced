"""Finishing a part: cut its window, complete its record, schedule its reject, then store it and publish it."""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from .faults import Faults
from .health import Belt, Counters
from .ports import Mcu, PartSink, Pipeline, Store
from .tracker import PartWindow

if TYPE_CHECKING:
    from .colour_head import ColourHead, ColourShot
    from .heads import HeadJoiner, Joined

log = logging.getLogger(__name__)


@dataclass
class PartResult:
    window: PartWindow
    record: dict          # as stored and published
    latency_ms: float     # the frame that closed the window -> stored (0 for windows cut at a recording's end)
    reject_at: int | None
    colour: "ColourShot | None" = None   # the colour head's shot of the part (a station with one)


OnPart = Callable[[PartResult], None]


class RejectSender:
    """The MCU's reject commands on a thread of their own, in the order given. A command waits for the MCU's
    answer (measured 15-25 ms on the emulated UART, up to the link's retries on a noisy line): handed over
    here, a failing part is stored and published without waiting for it, and the processing thread goes on with
    the next frames. Bounded: with `keep` waiting, a command is sent on the caller's thread instead (`inline`,
    counted; the MCU holds 4 pending rejects, so this is a stuck link, not a busy one). The thread ends itself
    after IDLE_S with nothing to send and starts again with the next reject (no lifetime to manage).

    `send` returns once the thread has begun that command (at most START_WAIT_S): the command's bytes are then
    on their way before the part is stored (as a rule: the thread holds the interpreter until it waits for the
    answer, or for the switch interval), so
    a daemon killed right after the store's commit has still handed the MCU the reject of a stored part, as
    when the command was sent on the caller's thread; only the answer is no longer waited for."""

    IDLE_S = 2.0
    START_WAIT_S = 0.05

    def __init__(self, mcu: Mcu, faults: Faults, *, keep: int = 64) -> None:
        self.mcu = mcu
        self.faults = faults
        self._queue: queue.Queue[int] = queue.Queue(maxsize=keep)
        self._lock = threading.Lock()
        self._begun = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._busy = 0              # handed over and not yet answered
        self._tickets = 0           # commands handed over so far
        self._started = 0           # of them, begun by the thread
        self.sent = 0
        self.inline = 0

    def send(self, count: int) -> None:
        with self._lock:
            try:
                self._queue.put_nowait(int(count))
            except queue.Full:
                self.inline += 1
                queued = False
            else:
                self._busy += 1
                self._tickets += 1
                ticket = self._tickets
                queued = True
                if self._thread is None:
                    self._thread = threading.Thread(target=self._run, name="edge-rejects", daemon=True)
                    self._thread.start()
                # (behind an older command still waiting for its answer it is not begun yet: then go on)
                self._begun.wait_for(lambda: self._started >= ticket, timeout=self.START_WAIT_S)
        if not queued:
            self.mcu.schedule_reject(count)

    def pending(self) -> int:
        """Rejects handed over whose command has not been answered yet."""
        with self._lock:
            return self._busy

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait (bounded) until every reject handed over has been sent; True if they all were."""
        end = time.monotonic() + timeout
        while self.pending():
            if time.monotonic() > end:
                return False
            time.sleep(0.002)
        return True

    def _run(self) -> None:
        while True:
            try:
                count = self._queue.get(timeout=self.IDLE_S)
            except queue.Empty:
                with self._lock:
                    if self._queue.empty():
                        self._thread = None
                        return
                continue
            with self._lock:
                self._started += 1
                self._begun.notify_all()
            try:
                self.mcu.schedule_reject(count)    # (the MCU adapter says when the MCU refuses: a fault)
            except Exception as exc:  # a bug must not end the thread and leave the rejects behind it unsent
                if self.faults.add(f"reject at count {count} not sent: {exc!r}"):
                    log.exception("reject failed")
            with self._lock:
                self._busy -= 1
                self.sent += 1


class PartFinisher:
    """`finish(window, closed_t_us)` measures every part the laser saw in the window. A failing part is
    rejected at its own centre plus `reject_offset` (several parts may share one gate window), unless that
    count has passed (`rejects_late`, and a fault says what to change). The reject is scheduled before the
    part is stored, so a full disk never delays a diverter; a part the store refuses is held in memory and
    published anyway (`store_failures`, a fault), and `tick` writes it once there is room and applies the
    store's retention. `publisher`, `mcu`, `on_part` are None when absent (no Zenoh in a test, no MCU in a
    replay); `results` keeps the newest `keep` results. `reject_async`: the MCU's reject commands go out on
    their own thread (RejectSender), handed over before the part is stored: the part's publication does not wait
    for the MCU's answer (the daemon's choice; the default sends them on the caller's thread)."""

    RETRY_EVERY_S = 1.0     # a refused part is written again this often
    PRUNE_EVERY_S = 60.0    # the store's retention runs this often
    PRUNE_ROWS = 50         # rows it deletes at most per tick
    PRUNE_BACKLOG_S = 0.5   # the next tick, while there is more to delete

    def __init__(self, pipeline: Pipeline, store: Store, publisher: PartSink | None, mcu: Mcu | None,
                 reject_offset: int, counters: Counters, faults: Faults, belt: Belt,
                 on_part: OnPart | None = None, keep: int = 1000, colour: "ColourHead | None" = None,
                 joiner: "HeadJoiner | None" = None, reject_async: bool = False) -> None:
        # a station with a colour head: each laser part waits (bounded: heads.HeadJoiner) for its colour shot
        self.colour = colour
        self.joiner = joiner
        self.pipeline = pipeline
        self.store = store
        self.publisher = publisher
        self.mcu = mcu
        self.rejects = RejectSender(mcu, faults) if (reject_async and mcu is not None) else None
        self.reject_offset = reject_offset
        self.counters = counters
        self.faults = faults
        self.belt = belt
        self.on_part = on_part
        self.results: collections.deque[PartResult] = collections.deque(maxlen=keep)
        self.store_failures = 0       # parts the store refused (held in memory, published anyway)
        self._next_retry = 0.0
        self._lost_seen = 0
        self._next_prune = 0.0

    def flush_rejects(self, timeout: float = 5.0) -> bool:
        """Every reject handed to the MCU sent (bounded wait): before the station stops."""
        return self.rejects is None or self.rejects.flush(timeout)

    def tallies(self) -> dict:
        """The finisher's counters for status (beside health.Counters)."""
        return {"store_failures": self.store_failures}

    def tick(self, now: float | None = None) -> None:
        """From the processing loop: write held parts again, and run retention now and then."""
        now = time.monotonic() if now is None else now
        if self.joiner is not None:
            self.join(now)
        if now >= self._next_retry:
            self._next_retry = now + self.RETRY_EVERY_S
            if self.store.stats()["parts_held"]:
                self.store.retry_held()
        if now >= self._next_prune:
            # a few rows a tick, on this thread: a backlog (a first run, a big budget cut) drains within
            # minutes and never stalls a part for more than one small transaction
            more = self.store.prune(max_rows=self.PRUNE_ROWS) == self.PRUNE_ROWS
            self._next_prune = now + (self.PRUNE_BACKLOG_S if more else self.PRUNE_EVERY_S)

    def finish(self, window: PartWindow, closed_t_us: int | None) -> None:
        if window.unseen:           # a part the laser cannot have seen whole (journal.py): not cut, said why
            self.unmeasured(window, window.review or "not seen", divert=window.divert)
            return
        cuts = self.pipeline.cut(window.start, window.end)
        if not cuts:
            # the gate or the laser saw something the inspection found no part in: published as not measured
            self.counters.empty_windows += 1
            self.unmeasured(window, window.review or f"no part found in its window (counts {window.start}.."
                                                     f"{window.end}): below the height threshold, or not seen whole")
            return
        for measurements, patch, hm_meta in cuts:
            self._finish_one(window, measurements, patch, hm_meta, closed_t_us)

    def unmeasured(self, window: PartWindow, reason: str, *, divert: bool = True) -> None:
        """A part that was there but could not be measured: stored and published as a part saying why
        (`not_measured`), never dropped; decided "fail" (an uninspected part is diverted, if still in time and
        `divert`: its counts are exact)."""
        record = {"class": "unmeasured", "decision": "fail", "not_measured": f"not measured: {reason}"[:1000],
                  "encoder_start": window.start, "encoder_end": window.end, "centre_count": window.centre}
        if window.gate_in >= 0:
            record.update(gate_in=window.gate_in, gate_out=window.gate_out)
        self.counters.parts_not_measured += 1
        reject = self._reject(window, record) if divert else None
        if self.joiner is not None:     # the colour head may have measured it: it waits for its shot too
            self.joiner.add_laser(record, (window, None, None, reject, True))
            return
        self._store_publish(window, record, None, None, None, reject)

    def join(self, now: float | None = None, final: bool = False) -> None:
        """Take the colour head's new shots and publish every part whose join is decided (heads.HeadJoiner)."""
        for text in self.colour.take_faults():
            self.faults.add(text)
        if (self.colour.exhausted.is_set() and getattr(self.colour.source, "live", True) and not final
                and not self.colour.stopping):
            self.faults.add("colour head: its camera stopped delivering (or its thread ended): parts are "
                            "published with the colour head missing; check the colour camera")
        progress = self.joiner.progress()     # before taking: a shot that comes meanwhile waits for the next tick
        self.joiner.add_shots(self.colour.take())
        for joined in self.joiner.ready(now, final, progress):
            self._publish_joined(joined)

    def end(self, timeout: float = 30.0) -> None:
        """The source ran out: wait (bounded) for the colour head to finish its shots, then decide every join."""
        if self.joiner is None:
            return
        # a long colour backlog (a recording read flat out) is waited for while it still makes progress
        done = -1
        while not self.colour.exhausted.wait(timeout) and self.colour.shots > done:
            done = self.colour.shots
        self.join(final=True)

    def _finish_one(self, window: PartWindow, measurements: dict, patch: np.ndarray, hm_meta: dict,
                    closed_t_us: int | None) -> None:
        measurements = dict(measurements)
        measurements.update(encoder_start=window.start, encoder_end=window.end,
                            gate_in=window.gate_in, gate_out=window.gate_out)
        if window.review is not None:
            measurements["review"] = window.review[:1000]    # measured, but flagged for a person to check
        if self.joiner is None:
            self._store_publish(window, measurements, patch, hm_meta, closed_t_us, self._reject(window, measurements))
            return
        # the laser head's decision is not held up by the colour head: with class_head laser the reject is
        # scheduled now; the part record waits for its colour shot (bounded) before it is stored and published
        reject_at = self._reject(window, measurements) if self.joiner.settings().class_head == "laser" else None
        measurements.setdefault("centre_count", window.centre)     # where the colour head will see it
        self._note_latency(closed_t_us)
        # (decided: the laser's verdict stands and its reject, if any, is scheduled; else the join decides)
        self.joiner.add_laser(measurements, (window, patch, hm_meta, reject_at, reject_at is not None
                                             or self.joiner.settings().class_head == "laser"))

    def _publish_joined(self, joined: "Joined") -> None:
        record, shot = joined.record, joined.shot
        if joined.laser is None:        # a colour-only part: no laser map
            count = int(record["centre_count"])
            window, patch, hm_meta, reject_at, decided = PartWindow(count, count, count, count), None, None, None, False
        else:
            window, patch, hm_meta, reject_at, decided = joined.laser.payload
        if not decided and record.get("decision") != "pass":
            reject_at = self._reject(window, record)
        elif reject_at is not None:
            record["reject_at"] = reject_at
        if patch is None and shot is not None and shot.heightmap is not None:
            patch, hm_meta = shot.heightmap, dict(shot.hm_meta or {})
        self._store_publish(window, record, patch, hm_meta, None, reject_at, shot, latency=False)

    def _reject(self, window: PartWindow, measurements: dict) -> int | None:
        """A failing part's reject count, scheduled on the MCU unless it has passed (then counted and told)."""
        c = self.counters
        reject_at = None
        if measurements.get("decision") != "pass":
            centre = int(measurements.get("centre_count", window.centre))
            reject_at = centre + self.reject_offset
            measurements["reject_at"] = reject_at
            # decided and scheduled before storing: the diverter must not wait on (or fail with) the disk
            if self.mcu is not None:
                if self.belt.encoder >= reject_at:
                    c.rejects_late += 1
                    self.faults.add("a failing part's reject came too late (its count had already passed the "
                                    "diverter); increase mcu.reject_offset or move the diverter downstream")
                else:
                    if self.rejects is not None:
                        self.rejects.send(reject_at)
                    else:
                        self.mcu.schedule_reject(reject_at)
                    c.rejects_scheduled += 1
        return reject_at

    def _note_latency(self, closed_t_us: int | None) -> float:
        """The laser head's latency: the frame that closed the window -> the part decided."""
        c = self.counters
        latency_ms = 0.0
        if closed_t_us is not None:
            latency_ms = (time.monotonic_ns() // 1000 - closed_t_us) / 1000.0
        c.last_latency_ms = latency_ms
        c.max_latency_ms = max(c.max_latency_ms, latency_ms)
        return latency_ms

    def _store_publish(self, window: PartWindow, measurements: dict, patch, hm_meta, closed_t_us: int | None,
                       reject_at: int | None, shot: "ColourShot | None" = None, latency: bool = True) -> None:
        c = self.counters
        stored = self.store.add(measurements, patch, hm_meta)      # stored (or held) before it is published
        if not stored.durable:
            self.store_failures += 1
            # retention may make room: run it soon (not at every part: a prune scans the store)
            self._next_prune = min(self._next_prune, time.monotonic() + 5.0)
            self.faults.add(f"part store: {self.store.problem}; parts are "
                            f"held in memory, published, and written when there is room (free disk space)")
            lost = self.store.stats()["parts_lost"]
            if lost > self._lost_seen:
                self._lost_seen = lost
                self.faults.add("part store: parts lost: the disk refused them and the memory hold "
                                "(store.hold_parts) was full (counter parts_lost); free disk space now")
        if self.publisher is not None:
            if shot is not None and shot.measurements is not None:
                self.publisher.publish_colour(stored.record, shot)    # its live view, before the part goes out
            self.publisher.notify()
        latency_ms = self._note_latency(closed_t_us) if latency else 0.0
        c.parts += 1
        result = PartResult(window, stored.record, latency_ms, reject_at, shot)
        self.results.append(result)
        if self.on_part is not None:
            self.on_part(result)

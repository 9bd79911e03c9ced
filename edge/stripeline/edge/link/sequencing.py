"""The MCU's numbered event and trigger streams, delivered in order as edge events; gaps asked for again."""

from __future__ import annotations

import threading

from stripeline.proto import uart as P
from .counts import CountClock
from .events import EventSink, FaultEvent, GateEdge, LinkEvent, LostEvent, TriggerPulse
from .jobs import Repair, RepairQueue


class Resequencer:
    """Delivers a sequence-numbered stream in order, noting the gaps to be asked for again."""

    def __init__(self, modulo: int):
        self.mod = modulo
        self.expected = None
        self.held = {}                         # seq -> item, or None for a seq given up (< modulo/2 of them)
        self.missing = set()                   # seqs known missing and not given up

    def reset(self, expected):
        self.expected = expected
        self.held.clear()
        self.missing.clear()

    def push(self, seq, item):
        """Returns (deliverable items in order, seqs now known missing)."""
        if self.expected is None:
            self.expected = seq
        ahead = (seq - self.expected) % self.mod
        if ahead >= self.mod // 2:
            return [], []                       # a duplicate of something delivered
        self.held[seq] = item
        self.missing.discard(seq)
        return self._drain(), self._mark_missing(ahead)

    def note_head(self, head):
        """The sender's next seq is `head`. With nothing held, every seq before it is missing: the newest got
        lost, and nothing later arrived to show the gap. Returns the seqs now known missing."""
        if self.expected is None or self.held:
            return []
        ahead = (head - self.expected) % self.mod
        return self._mark_missing(ahead) if ahead < self.mod // 2 else []

    def give_up(self, seq):
        """Skip a seq that cannot be recovered; returns what becomes deliverable."""
        self.missing.discard(seq)
        self.held[seq] = None
        return self._drain()

    def _mark_missing(self, ahead):
        new = []
        for i in range(ahead):
            s = (self.expected + i) % self.mod
            if s not in self.held and s not in self.missing:
                self.missing.add(s)
                new.append(s)
        return new

    def _drain(self):
        out = []
        while self.expected in self.held:
            item = self.held.pop(self.expected)
            self.missing.discard(self.expected)
            if item is not None:
                out.append(item)
            self.expected = (self.expected + 1) % self.mod
        return out


class EventStream:
    """Gate and fault events (seq mod 256) and trigger reports (k mod 65536) to `sink`, each stream in order,
    counts and times made continuous by `clock`. A gap becomes a Repair job; a seq the MCU no longer has is
    skipped with a LostEvent. Fed by the reader thread; `give_up` comes from the service thread."""

    def __init__(self, clock: CountClock, repairs: RepairQueue, sink: EventSink) -> None:
        self.lost = 0
        self._clock = clock
        self._repairs = repairs
        self._sink = sink
        self._events = Resequencer(256)
        self._triggers = Resequencer(65536)
        self._trig_index = 0                   # every pulse since the link opened
        self._trig_last_k = 0
        self._lock = threading.Lock()

    # ---- (re)starting the streams ----

    def start(self, event_head: int) -> None:
        """At the handshake: events from the MCU's head on (what happens from now on), triggers from the next."""
        with self._lock:
            self._events.reset(event_head)
            self._triggers.reset(None)

    def restart_triggers(self) -> None:
        """The trigger interval is (re)set: the MCU numbers its pulses from 1 again."""
        with self._lock:
            self._triggers.reset(1)
            self._trig_last_k = 0

    def restart_after_reset(self) -> None:
        """The MCU restarted: its events count from 0 (its BOOT event), its triggers from the first one seen."""
        with self._lock:
            self._events.reset(0)
            self._triggers.reset(None)
            self._trig_last_k = 0

    # ---- the reader thread's side ----

    def event(self, msg: P.Event) -> None:
        with self._lock:
            ready, missing = self._events.push(msg.seq, msg)
        self._ask_again("event", missing)
        for ev in ready:
            self._deliver_event(ev)

    def trigger(self, msg: P.Trigger) -> None:
        with self._lock:
            if self._triggers.expected is None:
                self._triggers.reset(msg.k)
            ready, missing = self._triggers.push(msg.k, msg)
            pulses = [self._pulse(tr) for tr in ready]
        self._ask_again("trigger", missing)
        for p in pulses:
            self._sink(p)

    def note_head(self, event_head: int) -> None:
        """A status's event head: a newest event lost on the line shows only here."""
        with self._lock:
            missing = self._events.note_head(event_head)
        self._ask_again("event", missing)

    # ---- the service thread's side ----

    def still_missing(self, kind: str, seq: int) -> bool:
        with self._lock:
            return seq in self._stream(kind).missing

    def give_up(self, kind: str, seq: int) -> None:
        """The MCU no longer has `seq`: report it lost, deliver what waited behind it."""
        self.lost += 1
        with self._lock:
            ready = self._stream(kind).give_up(seq)
            pulses = [self._pulse(tr) for tr in ready] if kind == "trigger" else []
        self._sink(LostEvent(kind, seq))
        if kind == "trigger":
            for p in pulses:
                self._sink(p)
        else:
            for ev in ready:
                self._deliver_event(ev)

    # ---- internals ----

    def _stream(self, kind: str) -> Resequencer:
        return self._events if kind == "event" else self._triggers

    def _ask_again(self, kind: str, seqs: list[int]) -> None:
        for s in seqs:
            self._repairs.put(Repair(kind, s))

    def _deliver_event(self, ev: P.Event) -> None:
        ms = self._clock.unwrap_ms(ev.ms16)
        count = self._clock.edge_count(ev.count)
        item: LinkEvent | None = None
        if ev.is_gate:
            item = GateEdge(ev.gate, ev.blocked, count, ms, ev.seq)
        elif ev.is_fault:
            item = FaultEvent(ev.fault_code, P.FAULT_NAMES.get(ev.fault_code, "fault"), count, ms)
        # (a BOOT event tells nothing more: a reset is recognised from the status uptime, see CountClock)
        if item is not None:
            self._sink(item)

    def _pulse(self, tr: P.Trigger) -> TriggerPulse:
        """Called with the lock held. The index steps by k's step, so pulses given up still take their numbers."""
        step = (tr.k - self._trig_last_k) % 65536
        self._trig_last_k = tr.k
        self._trig_index += step if step else 1
        return TriggerPulse(self._trig_index, tr.k, self._clock.edge_count(tr.count))

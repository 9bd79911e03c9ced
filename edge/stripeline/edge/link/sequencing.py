"""The MCU's numbered event and trigger streams as edge events (events in order, triggers as they come); gaps asked for again."""

from __future__ import annotations

import collections
import threading

from stripeline.proto import uart as P
from .counts import CountClock
from .events import CaptureEvent, CaptureMissed, EventSink, FaultEvent, GateEdge, LinkEvent, LinkFault, LostEvent, TriggerPulse
from .jobs import Repair, RepairQueue

# How far back the MCU can still answer: REPLAY for the last EVENT_SLOTS events, GET_TRIGGER for the last 255
# triggers of the run. A gap reaching further back is given up at once for the part beyond (counted as lost),
# so one gap queues at most this many repairs.
EVENT_REACH = P.EVENT_SLOTS
TRIGGER_REACH = 255
# How far ahead of the newest status's head a frame may be and still be believed: the events and triggers
# the MCU can make in a few telemetry periods. A frame further ahead is a stale replay from long ago (mod 256)
# or a corrupted frame whose CRC happened to match: refused and counted, never delivered or repaired.
EVENT_AHEAD_MAX = 16
TRIGGER_AHEAD_MAX = 1024


class Resequencer:
    """Delivers a sequence-numbered stream in order, noting the gaps to be asked for again. `reach` bounds the
    gap that is asked for (older seqs are given up), `ahead_max` how far past the sender's known head
    (`note_head`) a seq is believed.

    `in_order=False` (the trigger reports): each item is delivered as it arrives, a gap's items when they come
    (asked again, or merely late), each once; the gaps are noted and asked for the same way. For a stream
    whose items carry their own number and are looked up by it (a trigger's count), holding every later one
    back behind a gap only delays them all: under line noise on a starved CPU the repairs fall behind the
    losses and the whole stream stood still for seconds (frames waiting past their pairing time, dropped)."""

    def __init__(self, modulo: int, *, reach: int, ahead_max: int, in_order: bool = True):
        self.mod = modulo
        self.reach = reach
        self.ahead_max = ahead_max
        self.in_order = in_order
        self.expected = None
        self.head = None                       # the sender's next seq as its newest status said
        self.held = {}                         # seq -> item, or None for a seq given up (< modulo/2 of them)
        self.missing = set()                   # seqs known missing and not given up
        self.duplicates = 0
        self.refused = 0

    def reset(self, expected):
        self.expected = expected
        self.head = None
        self.held.clear()
        self.missing.clear()

    def push(self, seq, item):
        """Returns (deliverable items in order, seqs now known missing, seqs skipped as out of reach, refused)."""
        if self.expected is None:
            self.expected = seq
        ahead = (seq - self.expected) % self.mod
        if ahead >= self.mod // 2:
            if not self.in_order and seq in self.missing:
                self.missing.discard(seq)
                return [item], [], [], False    # a gap's item, late or asked again: delivered now
            self.duplicates += 1
            return [], [], [], False            # a duplicate of something delivered (or a stale replay)
        if ahead > self._limit():
            self.refused += 1
            return [], [], [], True
        if not self.in_order:
            return self._push_now(seq, item)
        self.held[seq] = item
        self.missing.discard(seq)
        skipped = self._skip_beyond_reach(seq)
        ready = self._drain()
        return ready, self._mark_missing(self._before(seq)), skipped, False

    def note_head(self, head):
        """The sender's next seq is `head`. The part of a gap beyond reach is skipped; with nothing held, every
        seq before the head is missing (the newest got lost, and nothing later arrived to show the gap).
        Returns (seqs now known missing, seqs skipped, items now deliverable)."""
        if self.expected is None:
            return [], [], []
        ahead = (head - self.expected) % self.mod
        if ahead >= self.mod // 2:
            return [], [], []                   # an old status (or a stream restarted since)
        self.head = head
        if not self.in_order:
            skipped = self._skip_old(head)
            return self._mark_missing(self._before(head)), skipped, []
        skipped = self._skip_beyond_reach(head)
        ready = self._drain() if skipped else []
        if self.held:
            return [], skipped, ready
        return self._mark_missing(self._before(head)), skipped, ready

    def give_up(self, seq):
        """Skip a seq that cannot be recovered; returns (what becomes deliverable, whether it was still missing)."""
        if seq not in self.missing:
            return [], False                    # it arrived meanwhile, or the stream was restarted
        self.missing.discard(seq)
        if not self.in_order:
            if (seq - self.expected) % self.mod < self.mod // 2:
                self.held[seq] = None           # (not yet passed: skipped when the stream gets there)
            return [], True
        self.held[seq] = None
        return self._drain(), True

    # ---- in_order=False ----

    def _push_now(self, seq, item):
        """`seq` at or past the next expected one: delivered now; the seqs between noted missing (those given
        up already are passed over), the newest `reach` only (older ones skipped)."""
        skipped = self._skip_old(seq)
        missing = self._mark_missing(self._before(seq))
        for i in range(self._before(seq)):
            self.held.pop((self.expected + i) % self.mod, None)
        self.held.pop(seq, None)
        self.missing.discard(seq)
        self.expected = (seq + 1) % self.mod
        return [item], missing, skipped, False

    def _skip_old(self, newest):
        """Seqs missing (or not yet seen) more than `reach` before `newest`: the sender no longer has them.
        The stream's next expected seq moves up to `newest - reach` if it was further back."""
        skipped = []
        behind = self._before(newest)
        for s in [s for s in self.missing if (newest - 1 - s) % self.mod >= self.reach]:
            self.missing.discard(s)
            skipped.append(s)
        seen = set(skipped)
        for i in range(max(0, behind - self.reach)):
            s = (self.expected + i) % self.mod
            if self.held.pop(s, 0) == 0 and s not in seen:   # (one given up already was counted then)
                skipped.append(s)
        if behind > self.reach:
            self.expected = (newest - self.reach) % self.mod
        return skipped

    def _before(self, seq):
        """How many seqs from the expected one up to `seq` (0 if `seq` is not ahead)."""
        ahead = (seq - self.expected) % self.mod
        return ahead if ahead < self.mod // 2 else 0

    def _limit(self):
        if self.head is None:
            return self.ahead_max
        d = (self.head - self.expected) % self.mod
        if not self.in_order and d >= self.mod // 2:
            return self.ahead_max               # delivered past the last status's head: from the newest on
        return d + self.ahead_max

    def _skip_beyond_reach(self, newest):
        """Seqs more than `reach` before `newest` that are not here: the sender no longer has them (given up
        here, delivered past by the next _drain)."""
        skipped = []
        for i in range(self._before(newest) - self.reach):
            s = (self.expected + i) % self.mod
            if s not in self.held:
                self.held[s] = None
                skipped.append(s)
            self.missing.discard(s)
        return skipped

    def _mark_missing(self, ahead):
        new = []
        for i in range(min(ahead, self.reach)):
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
    """Gate and fault events (seq mod 256, in order) and trigger reports (k mod 65536, each as it comes) to `sink`,
    counts and times made continuous by `clock`. A gap becomes a Repair job (at most the MCU's reach of them);
    a seq the MCU no longer has is skipped with a LostEvent. Everything reaches `sink` from the reader thread:
    the service thread's give-ups wait in a small inbox until the reader's next turn (`flush`)."""

    def __init__(self, clock: CountClock, repairs: RepairQueue, sink: EventSink) -> None:
        self.lost = 0
        self.captures = 0                      # colour-head pulses delivered
        self.captures_missed = 0               # ... and parts the MCU said it could not capture
        # the gate-to-colour-head distance in force (Session.set_capture_distance), to name each capture's part
        self.capture_distance = 0
        self.refused = 0                       # frames refused as too far ahead (stale replays, bogus frames)
        self._clock = clock
        self._repairs = repairs
        self._sink = sink
        self._events = Resequencer(256, reach=EVENT_REACH, ahead_max=EVENT_AHEAD_MAX)
        # (triggers are looked up by number, not replayed in order: each delivered as it comes, see Resequencer)
        self._triggers = Resequencer(65536, reach=TRIGGER_REACH, ahead_max=TRIGGER_AHEAD_MAX, in_order=False)
        self._trig_heads = False               # statuses' trigger k describe the current run (after its ACK)
        self._trig_index = 0                   # every pulse since the link opened
        self._trig_last_k = 0
        self._lock = threading.Lock()
        self._given_up: collections.deque[tuple[str, int]] = collections.deque()   # from the service thread
        self._faults: collections.deque[LinkFault] = collections.deque(maxlen=64)   # (the same)
        self._history_wanted: set[int] = set()  # seqs from before the session, asked at the handshake
        self._history: dict[int, LinkEvent] = {}

    @property
    def duplicates(self) -> int:
        return self._events.duplicates + self._triggers.duplicates

    # ---- (re)starting the streams ----

    def start(self, event_head: int) -> None:
        """At the handshake: events from the MCU's head on (what happens from now on), triggers from the next."""
        with self._lock:
            self._events.reset(event_head)
            self._triggers.reset(None)

    def restart_triggers(self) -> None:
        """The trigger interval is about to be (re)set: the MCU numbers its pulses from 1 again."""
        with self._lock:
            self._triggers.reset(1)
            self._trig_last_k = 0
            self._trig_heads = False

    def triggers_restarted(self) -> None:
        """The MCU ACKed the new interval: statuses from now on carry the new run's trigger k."""
        with self._lock:
            self._trig_heads = True

    def restart_after_reset(self) -> None:
        """The MCU restarted: its events count from 0 (its BOOT event), its triggers from the first one seen."""
        with self._lock:
            self._events.reset(0)
            self._triggers.reset(None)
            self._trig_last_k = 0
            self._trig_heads = False

    # ---- the reader thread's side ----

    def want_history(self, seqs: list[int]) -> None:
        """The handshake asks for these seqs from before the session: they are kept aside, not delivered."""
        with self._lock:
            self._history_wanted = set(seqs)
            self._history = {}

    def take_history(self) -> list[LinkEvent]:
        """What came of the history asked for, in seq order (GateEdge, FaultEvent, CaptureEvent, CaptureMissed)."""
        with self._lock:
            order = sorted(self._history, key=lambda s: (s - self._events.expected) % 256)
            out = [self._history[s] for s in order]
            self._history_wanted, self._history = set(), {}
        return out

    def event(self, msg: P.Event) -> None:
        with self._lock:
            if msg.is_boot and self._events.expected != 0:
                # a restarted MCU's first event, ahead of the status that shows the reset: taken as the old
                # life's seq 0 it would make a phantom gap (the old life's last seqs "lost"); it carries nothing
                return
            if msg.seq in self._history_wanted:
                item = self._convert(msg)
                if item is not None:
                    self._history[msg.seq] = item
                return
            ready, missing, skipped, refused = self._events.push(msg.seq, msg)
        self._after_push("event", msg.seq, ready, missing, skipped, refused)

    def trigger(self, msg: P.Trigger) -> None:
        with self._lock:
            if self._triggers.expected is None:
                self._triggers.reset(msg.k)
            ready, missing, skipped, refused = self._triggers.push(msg.k, msg)
            pulses = [self._pulse(tr) for tr in ready]
        self._after_push("trigger", msg.k, pulses, missing, skipped, refused)

    def note_status(self, st: P.Status) -> None:
        """A status's event head and trigger k: a newest event lost on the line shows only here, and a gap
        beyond the MCU's reach is given up from here."""
        with self._lock:
            missing, skipped, ready = self._events.note_head(st.event_head)
            t_missing, t_skipped, t_ready = ([], [], [])
            if self._trig_heads and st.trigger_n and self._triggers.expected is not None:
                # (the newest k may still be on its way: a tick can fire while the status is being sent)
                t_missing, t_skipped, t_ready = self._triggers.note_head(st.trigger_k)
            pulses = [self._pulse(tr) for tr in t_ready]
        self._after_push("event", None, ready, missing, skipped, False)
        self._after_push("trigger", None, pulses, t_missing, t_skipped, False)

    def fault(self, item: LinkFault) -> None:
        """A fault found on another thread, delivered by the reader at its next turn."""
        self._faults.append(item)

    def flush(self) -> None:
        """The reader thread's turn for the give-ups and faults the service thread noted."""
        while self._faults:
            self._sink(self._faults.popleft())
        while self._given_up:
            kind, seq = self._given_up.popleft()
            with self._lock:
                ready, lost = self._stream(kind).give_up(seq)
                pulses = [self._pulse(tr) for tr in ready] if kind == "trigger" else []
            if not lost:
                continue
            self.lost += 1
            self._sink(LostEvent(kind, seq))
            self._deliver(kind, pulses if kind == "trigger" else ready)

    # ---- the service thread's side ----

    def still_missing(self, kind: str, seq: int) -> bool:
        with self._lock:
            return seq in self._stream(kind).missing

    def give_up(self, kind: str, seq: int) -> None:
        """The MCU no longer has `seq`: it is reported lost (and what waited behind it delivered) by the reader."""
        self._given_up.append((kind, seq))

    # ---- internals ----

    def _stream(self, kind: str) -> Resequencer:
        return self._events if kind == "event" else self._triggers

    def _after_push(self, kind, seq, ready, missing, skipped, refused) -> None:
        # (stable texts: a repeat is counted on the listed fault, never a new entry per frame)
        if refused:
            self.refused += 1
            self._sink(LinkFault("stale", f"MCU {kind} frames refused: too far from the stream's position (stale "
                                          f"replays or corrupted frames); counted in the link's 'refused'"))
            self._repairs.put(Repair("check"))          # a status tells where the stream really is
        if skipped:
            self.lost += len(skipped)
            if kind == "event":
                for s in skipped:
                    self._sink(LostEvent(kind, s))
            else:
                self._sink(LinkFault("repairs", f"trigger reports beyond the MCU's reach ({TRIGGER_REACH} back) were "
                                                f"lost: frames of those pulses cannot be paired; counted in the "
                                                f"link's 'lost'"))
        for s in missing:
            self._repairs.put(Repair(kind, s))
        self._deliver(kind, ready)

    def _deliver(self, kind: str, items: list) -> None:
        if kind == "trigger":
            for p in items:
                self._sink(p)
        else:
            for ev in items:
                self._deliver_event(ev)

    def _deliver_event(self, ev: P.Event) -> None:
        item = self._convert(ev)
        if isinstance(item, CaptureEvent):
            self.captures += 1
        elif isinstance(item, CaptureMissed):
            self.captures_missed += 1
        if item is not None:
            self._sink(item)

    def _convert(self, ev: P.Event) -> LinkEvent | None:
        ms = self._clock.unwrap_ms(ev.ms16)
        count = self._clock.edge_count(ev.count)
        item: LinkEvent | None = None
        if ev.is_gate:
            item = GateEdge(ev.gate, ev.blocked, count, ms, ev.seq)
        elif ev.is_fault:
            item = FaultEvent(ev.fault_code, P.FAULT_NAMES.get(ev.fault_code, "fault"), count, ms)
        elif ev.is_capture:
            reason = ev.capture_missed
            centre = count - self.capture_distance
            if reason is None:
                item = CaptureEvent(count, ms, ev.seq, centre)
            else:
                item = CaptureMissed(reason, count, ms, ev.seq, centre)
        # (a BOOT event tells nothing more: a reset is recognised from the status uptime, see CountClock)
        return item

    def _pulse(self, tr: P.Trigger) -> TriggerPulse:
        """Called with the lock held. The index steps by k's step, so pulses given up still take their numbers;
        a pulse behind the newest (a gap's, delivered late) takes the number that far back."""
        step = (tr.k - self._trig_last_k) % 65536
        if step >= 32768:
            return TriggerPulse(self._trig_index - (65536 - step), tr.k, self._clock.edge_count(tr.count))
        self._trig_last_k = tr.k
        self._trig_index += step if step else 1
        return TriggerPulse(self._trig_index, tr.k, self._clock.edge_count(tr.count))

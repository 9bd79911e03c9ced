"""Conveyor plant model with ground truth: belt dynamics, encoder edges, parts breaking IR gates, observed pulses
(camera trigger, reject, colour head with the part it caught)."""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Part:
    """One part on the belt: its length along the belt, the free belt between it and the part ahead
    (ignored for the first part, placed by Scenario.start_mm), and an opaque payload."""

    length_mm: float
    gap_mm: float = 50.0
    payload: Any = None


@dataclass
class Scenario:
    """Everything the plant needs to know; identical scenarios give identical runs."""

    parts: list = field(default_factory=list)
    start_mm: float = 0.0               # leading edge of the first part at t = 0 (belt coordinates)
    gate_a_mm: float = 60.0             # IR gate A (entry)
    gate_b_mm: float = 160.0            # IR gate B (exit)
    colour_head_mm: float | None = None  # the colour head's line on the belt (None: no colour head)
    roller_diameter_mm: float = 30.0
    counts_per_rev: int = 500
    speed_max_mm_s: float = 200.0       # belt speed at full duty, steady state
    motor_tau_s: float = 0.12           # first-order motor + belt inertia
    wobble: float = 0.03                # relative speed ripple of an eccentric roller, once per turn
    speed_noise: float = 0.01           # relative, low-pass filtered random speed variation
    jam_at_s: float | None = None       # the belt stops dead here (encoder stops), motor or not
    jam_for_s: float = 1e9
    line_noise: float = 0.0             # probability that a UART byte is corrupted, each direction
    reset_at_s: tuple = ()              # MCU resets (power glitch): s51 restarts from scratch
    seed: int = 1

    @property
    def counts_per_mm(self) -> float:
        return self.counts_per_rev / (math.pi * self.roller_diameter_mm)

    @property
    def colour_head_counts(self) -> int:
        """The gate-to-colour-head distance to give the MCU (McuLink.set_capture_distance), in encoder counts."""
        if self.colour_head_mm is None:
            raise ValueError("this scenario has no colour head (Scenario.colour_head_mm is None)")
        return int(round((self.colour_head_mm - self.gate_a_mm) * self.counts_per_mm))


@dataclass
class PulseRecord:
    t: float          # plant time, s
    count: int        # plant's encoder count (edges delivered) at that moment
    belt_mm: float


@dataclass
class CaptureRecord:
    """A colour-head pulse with its truth: `part` is the index of the part whose true centre was nearest the head
    at the pulse (None if no part's centre was within half its length of it), `centre_mm` that centre (belt
    coordinates, like the gates), `offset_mm` = centre_mm - the head's position (+ = already past it).
    `width_s` is the pulse's length once it has ended (set by whoever watches the pin: the emulator)."""

    t: float
    count: int
    belt_mm: float
    part: int | None
    centre_mm: float | None
    offset_mm: float | None
    width_s: float | None = None


@dataclass
class GateEdge:
    t: float
    gate: str         # "A" or "B"
    blocked: bool
    count: int        # encoder count at the edge: edges delivered before it
    part: int


class Plant:
    """Advances in quanta; given the motor drive over a quantum, yields the pin events in it."""

    def __init__(self, scenario: Scenario, *, keep: int = 20_000):
        self.sc = scenario
        self.rng = random.Random(scenario.seed)
        self.t = 0.0
        self.x = 0.0          # belt travel, mm
        self.v = 0.0          # belt speed, mm/s
        self._noise = 0.0
        self.count = 0        # encoder rising edges delivered
        self.enc_level = 0
        self.cpm = scenario.counts_per_mm
        # part 0's front is at start_mm; each later part trails the one before by its gap
        fronts, f = [], scenario.start_mm
        for i, p in enumerate(scenario.parts):
            if i:
                f -= scenario.parts[i - 1].length_mm + p.gap_mm
            fronts.append(f)
        self.fronts0 = fronts
        self.gate_blocked = {"A": False, "B": False}
        # the newest `keep` of each record (a soak runs for hours); `pulses` counts every pulse ever observed
        self.gate_edges: deque[GateEdge] = deque(maxlen=keep)
        self.triggers: deque[PulseRecord] = deque(maxlen=keep)
        self.rejects: deque[PulseRecord] = deque(maxlen=keep)
        self.captures: deque[CaptureRecord] = deque(maxlen=keep)
        self.pulses = {"trigger": 0, "reject": 0, "capture": 0}
        self.history = deque(maxlen=20000)  # (t, x) at the end of each step: the last ~20 s
        # belt-coordinate intervals over which each gate is blocked, sorted
        self._gate_events = {g: self._gate_schedule(pos) for g, pos in
                             (("A", scenario.gate_a_mm), ("B", scenario.gate_b_mm))}

    def _gate_schedule(self, pos: float):
        ev = []
        for i, (f0, p) in enumerate(zip(self.fronts0, self.sc.parts)):
            ev.append((pos - f0, True, i))                    # front reaches the beam
            ev.append((pos - f0 + p.length_mm, False, i))     # tail leaves it
        return sorted(ev)

    def jammed(self, t: float) -> bool:
        j = self.sc.jam_at_s
        return j is not None and j <= t < j + self.sc.jam_for_s

    def truth_count(self, x: float) -> int:
        return int(math.floor(x * self.cpm + 1e-9))

    def step(self, dt: float, drive: float):
        """Advance by dt with the motor driven at `drive` (0..1, PWM-averaged); returns the
        pin changes [(t, pin, level)] in (t, t+dt], pin in 'enc', 'A', 'B'."""
        sc = self.sc
        t0, x0 = self.t, self.x
        # motor and belt: first order towards the drive, plus ripple and noise
        target = sc.speed_max_mm_s * max(0.0, min(1.0, drive))
        self.v += (target - self.v) * (1.0 - math.exp(-dt / sc.motor_tau_s))
        if target == 0.0 and self.v < 0.5:
            self.v = 0.0                  # static friction: an undriven belt stops, it does not creep
        self._noise += (self.rng.gauss(0.0, 1.0) - self._noise) * min(1.0, dt / 0.05)
        circ = math.pi * sc.roller_diameter_mm
        ripple = 1.0 + sc.wobble * math.sin(2 * math.pi * x0 / circ) + sc.speed_noise * self._noise
        v = max(0.0, self.v * ripple)
        if self.jammed(t0 + dt):
            v = 0.0
            self.v = 0.0
        x1 = x0 + v * dt
        events = []
        new_edges = []
        if x1 > x0:
            # encoder: rising edge at each whole count, falling edge half a count later
            half0 = int(math.floor(x0 * self.cpm * 2 + 1e-9))
            half1 = int(math.floor(x1 * self.cpm * 2 + 1e-9))
            for h in range(half0 + 1, half1 + 1):
                te = t0 + (h / (2 * self.cpm) - x0) / v
                level = 1 if h % 2 == 0 else 0
                events.append((te, "enc", level))
            for g in ("A", "B"):
                sched = self._gate_events[g]
                while sched and sched[0][0] <= x1:
                    xe, blocked, part = sched.pop(0)
                    te = t0 + max(0.0, xe - x0) / v
                    events.append((te, g, 0 if blocked else 1))
                    self.gate_blocked[g] = blocked
                    new_edges.append(GateEdge(te, g, blocked, self.truth_count(min(xe, x1)), part))
        events.sort(key=lambda e: e[0])
        self.gate_edges.extend(sorted(new_edges, key=lambda e: e.t))
        for te, pin, level in events:
            if pin == "enc":
                self.enc_level = level
                if level:
                    self.count += 1
        self.t, self.x = t0 + dt, x1
        self._v_now = v
        self.history.append((self.t, x1))
        return events

    def x_back_at(self, t: float) -> float:
        """Belt position at an earlier time t (from the history, linear between steps)."""
        prev = None
        for tt, xx in reversed(self.history):
            if tt <= t:
                if prev is None:
                    return xx
                (t1, x1) = prev
                return xx + (x1 - xx) * (t - tt) / (t1 - tt) if t1 > tt else xx
            prev = (tt, xx)
        return 0.0

    def x_at(self, t: float) -> float:
        """Belt position at a time inside the last quantum (linear within it)."""
        v = getattr(self, "_v_now", 0.0)
        return max(0.0, self.x - v * (self.t - t))

    def observe(self, kind: str, t: float) -> PulseRecord | CaptureRecord:
        """Record a pulse of output `kind` ("trigger", "reject" or "capture") at time t, with the truth."""
        if kind not in self.pulses:
            raise ValueError(f"unknown output {kind!r}: one of {sorted(self.pulses)}")
        x = self.x_at(t)
        if kind == "capture":
            rec = self._capture_truth(t, x)
            self.captures.append(rec)
        else:
            rec = PulseRecord(t, self.truth_count(x), x)
            (self.triggers if kind == "trigger" else self.rejects).append(rec)
        self.pulses[kind] += 1
        return rec

    def _capture_truth(self, t: float, x: float) -> CaptureRecord:
        head = self.sc.colour_head_mm
        best = None
        if head is not None:
            for i, (f0, p) in enumerate(zip(self.fronts0, self.sc.parts)):
                centre = f0 + x - p.length_mm / 2
                off = centre - head
                if abs(off) <= p.length_mm / 2 and (best is None or abs(off) < abs(best[2])):
                    best = (i, centre, off)
        part, centre, off = best if best else (None, None, None)
        return CaptureRecord(t, self.truth_count(x), x, part, centre, off)

    def parts_now(self):
        """[(index, front_mm, length_mm, payload)] in belt coordinates (gates at scenario positions)."""
        return [(i, f0 + self.x, p.length_mm, p.payload)
                for i, (f0, p) in enumerate(zip(self.fronts0, self.sc.parts))]

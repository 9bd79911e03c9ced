"""Incremental part ends: each part's outline grows with the profiles, and it ends when the map closes behind it.

The laser sees a part as high points in consecutive profiles. A part is over at the first profile whose sheet's
foot has reached its last high point and which, seeing the belt there, saw nothing high over the part's
stretch: the outline is then closed (the sheet on this side lights tops ahead of their feet, so once its foot
is past a stretch of belt nothing on it can be lit again, and a connected footprint cannot grow across belt
the foot has shown clear). That is the first profile at or after the tail, not window padding plus two clear
profiles plus the gate's report over the MCU's UART. (It once waited for the foot to be a whole map row past
the last high point, 3 counts on the demo rig: 2.9 counts later on average over twelve rendered parts, 0.55 mm
or 12 ms at 45 mm/s of every part's latency, for a cut that measures the same: the rows past the foot are
unseen, NaN, in either cut.)

A profile at a count the belt already showed (a stopped belt) adds nothing: it is skipped. A frame gap
(frames that never came) is unseen belt, not clear belt: it neither closes a part nor starts a new one for
what follows it, so a part seen on both sides of the gap stays one part.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from .ports import Pipeline, Profile

MIN_SEEN = 0.25        # a profile that saw less of the belt than this (a dropout, a flash) proves nothing clear
MIN_PROFILES = 3       # high in fewer distinct profiles is a speck or a stopped belt's one stretch, not a part
GAP_STEPS = 2.5        # a step this many typical frame steps long is frames that never came


@dataclass(eq=False)
class Outline:
    """One part as the laser has seen it so far, in counts at which its points cross the laser line."""
    first: int
    last: int
    profiles: int = 1
    unseen: int = 0          # counts of frame gaps since its last high profile (belt nobody saw)
    closed_at: int | None = None


class Outlines:
    """`add(encoder, profile)` -> the outlines that closed with this profile; `close_all()` at a source's end.
    `past`: counts the sheet's foot must be past a part's last high point before a clear profile closes it
    (0: at it). `skipped_standstill`, `too_short` count what was not taken as a part."""

    def __init__(self, pipeline: Pipeline, *, merge_counts: int, past: int = 0) -> None:
        self.pipeline = pipeline
        self.merge_counts = int(merge_counts)   # high points this close (counts) are one part
        self.past = int(past)
        self.open: list[Outline] = []          # bounded by the parts under the sheet at once
        self._steps: collections.deque[int] = collections.deque(maxlen=16)
        self._last: int | None = None
        self.skipped_standstill = 0
        self.too_short = 0

    def add(self, encoder: int, profile: Profile) -> list[Outline]:
        if self._last is not None and encoder <= self._last:
            self.skipped_standstill += 1         # the belt did not move: the same stretch again
            return []
        step = None if self._last is None else encoder - self._last
        self._last = encoder
        gap = False
        if step is not None:
            # against the median of the recent steps, every step kept: one short step (the first frame of an
            # MCU's new life, off the old schedule) once made the typical step the shortest ever seen and
            # kept it so (gaps were not kept), so every later step was a gap and no part closed again
            typical = sorted(self._steps)[len(self._steps) // 2] if self._steps else None
            gap = typical is not None and step > GAP_STEPS * typical
            self._steps.append(step)
        touched = set()
        for lo, hi in self.pipeline.part_spans(profile, self.merge_counts):
            near = [o for o in self.open
                    if lo <= o.last + self.merge_counts + o.unseen and hi >= o.first - self.merge_counts]
            if near:
                o = near[0]
                for other in near[1:]:           # a span that bridges two outlines joins them
                    o.first, o.last = min(o.first, other.first), max(o.last, other.last)
                    o.profiles = max(o.profiles, other.profiles)
                    self.open.remove(other)
                o.first, o.last = min(o.first, lo), max(o.last, hi)
                if id(o) not in touched:
                    o.profiles += 1
                o.unseen = 0
            else:
                o = Outline(lo, hi)
                self.open.append(o)
            touched.add(id(o))
        closed = []
        seen = self._seen_fraction(profile)
        for o in list(self.open):
            if id(o) in touched:
                continue
            if gap:
                o.unseen += step                  # unseen belt after it: not evidence either way
                continue
            if encoder < o.last + self.past or seen < MIN_SEEN:
                continue
            if self.pipeline.clear_of(profile, o.first - self.merge_counts, o.last + self.merge_counts):
                o.closed_at = encoder
                closed.append(o)
                self.open.remove(o)
        return self._keep(closed)

    def close_all(self) -> list[Outline]:
        closed, self.open = self.open, []
        return self._keep(closed)

    def _keep(self, closed: list[Outline]) -> list[Outline]:
        out = []
        for o in closed:
            if o.profiles < MIN_PROFILES:
                self.too_short += 1
            else:
                out.append(o)
        return out

    def _seen_fraction(self, profile: Profile) -> float:
        z = np.asarray(self.pipeline.live(profile), dtype=np.float64)
        return float(np.isfinite(z).mean()) if z.size else 0.0

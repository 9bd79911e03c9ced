"""Part windows: opened by the entry gate (by the laser itself in a replay), ready once the sheet has left them."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from .ports import Pipeline, Profile
from .tracker import PartTracker, PartWindow


@dataclass(eq=False)
class _ClearRun:
    """Profiles in a row that saw a stretch of belt clear (two in a row: the sheet has left it)."""
    profiles: int = 0


@dataclass(eq=False)
class _Seen:
    """Virtual gates: the belt stretch (counts) where the laser saw one part's high points so far."""
    first: int
    last: int
    run: _ClearRun = field(default_factory=_ClearRun)


class PartWindows:
    """With an MCU the entry gate's edges open windows (`on_gate`, from the link's thread); without one
    (`virtual`, a replay) the laser's own profiles do. `advance(encoder, profile)` after each processed frame
    returns the windows the sheet has left, each once."""

    def __init__(self, pipeline: Pipeline, virtual: bool, gate_to_laser: int, padding: int) -> None:
        self.pipeline = pipeline
        self.virtual = virtual
        self.padding = max(padding, pipeline.min_padding_counts)
        self.ready_delay = pipeline.ready_delay_counts
        self.tracker = PartTracker(0 if virtual else gate_to_laser, self.padding)
        self._seen: list[_Seen] = []                   # bounded by the parts under the sheet at once
        self._runs: dict[PartWindow, _ClearRun] = {}   # one per waiting window
        self._lock = threading.Lock()

    def on_gate(self, blocked: bool, count: int) -> None:
        with self._lock:
            self.tracker.on_gate(blocked, count)

    def advance(self, encoder: int, profile: Profile | None) -> list[PartWindow]:
        """The laser is at `encoder` and saw `profile` (None: no profile from this frame)."""
        if self.virtual and profile is not None:
            self._virtual_gate(encoder, profile)
        with self._lock:
            ready = []
            for w in self.tracker.waiting:
                if self._sheet_clear(self._runs.setdefault(w, _ClearRun()), encoder, w.start, w.end, profile):
                    ready.append(w)
                    self.tracker.take(w)
                    self._runs.pop(w, None)
        return ready

    def close_all(self) -> list[PartWindow]:
        """The source ran out (a recording's end): nothing more will come, so every part seen is ready."""
        with self._lock:
            for s in self._seen:
                self.tracker.on_gate(True, s.first)
                self.tracker.on_gate(False, s.last)
            self._seen = []
        return self.advance(10**15 + self.ready_delay, None)

    def needed_from(self, encoder: int) -> int:
        """The oldest count a window still open or waiting may need profiles from."""
        with self._lock:
            starts = [w.start for w in self.tracker.waiting]
            if self.tracker.open_since is not None:
                starts.append(self.tracker.open_since + self.tracker.gate_to_laser - self.padding)
            starts += [s.first - self.padding for s in self._seen]
        return min(starts + [encoder - self.padding - self.tracker.gate_to_laser])

    def _virtual_gate(self, encoder: int, profile: Profile) -> None:
        """A replay has no IR gate: profiles that see something above the threshold make the parts; a part's
        window is where its high points lie on the belt (in counts; belt-fixed, so two parts never blur). A
        window closes once the sheet no longer sees anything on it (a shadowed stretch does not split it)."""
        for lo, hi in self.pipeline.part_spans(profile, self.padding):
            for s in self._seen:
                if lo <= s.last + self.padding and hi >= s.first - self.padding:
                    s.first, s.last = min(s.first, lo), max(s.last, hi)
                    s.run.profiles = 0
                    break
            else:
                self._seen.append(_Seen(lo, hi))
        for s in list(self._seen):
            if self._sheet_clear(s.run, encoder, s.first - self.padding, s.last + self.padding, profile):
                self._seen.remove(s)
                with self._lock:
                    self.tracker.on_gate(True, s.first)
                    self.tracker.on_gate(False, s.last)

    def _sheet_clear(self, run: _ClearRun, encoder: int, start: int, end: int, profile: Profile | None) -> bool:
        """Has the laser sheet left this stretch of belt? Where the sheet lights tops ahead of their feet, once
        its foot is past `end` and two profiles in a row see nothing above the threshold there. Where tops are
        lit later, only after `ready_delay` counts more (the tallest part the station takes, leaning sheet)."""
        if encoder - self.ready_delay >= end:
            return True
        if self.pipeline.tops_lit_later:
            return False     # a top may still be lit after its foot: only the hard bound is safe
        if encoder <= end or profile is None or not self.pipeline.clear_of(profile, start, end):
            run.profiles = 0
            return False
        run.profiles += 1
        return run.profiles >= 2

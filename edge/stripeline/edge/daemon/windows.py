"""Part windows: a part ends when the laser's map closes behind it (daemon/outlines.py); the gate cross-checks."""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
from .journal import ESTIMATE_MARGIN_COUNTS
from .outlines import Outline, Outlines
from .ports import Pipeline, Profile
from .tracker import PartTracker, PartWindow

log = logging.getLogger(__name__)


class PartWindows:
    """`advance(encoder, profile)` after each processed frame returns the part windows ready to cut, each once.

    A part's end is decided by the laser (Outlines): one clear profile past its last high point, whatever
    the entry gate says. With an MCU, the gate's windows (`on_gate`, from the link's thread) are the
    cross-check, not the clock: a laser part with no gate window over it (`laser_only`), or a gate window
    the laser never closed an outline in by its hard bound (`gate_only`, then cut as before, so a part the
    laser somehow missed is still measured) is a disagreement, counted in `disagreements` and reported to
    `faults` when given. Where the sheet lights tops after their feet (`tops_lit_later`) a clear profile
    proves nothing about a taller top still to come: there windows close at the hard bound (ready_delay)."""

    def __init__(self, pipeline: Pipeline, virtual: bool, gate_to_laser: int, padding: int, *, faults=None) -> None:
        self.pipeline = pipeline
        self.virtual = virtual
        self.padding = max(padding, pipeline.min_padding_counts)
        self.ready_delay = pipeline.ready_delay_counts
        self.tracker = PartTracker(0 if virtual else gate_to_laser, self.padding)
        self.outlines = Outlines(pipeline, merge_counts=self.padding)
        self.incremental = not pipeline.tops_lit_later
        self.faults = faults
        self.disagreements = {"laser_only": 0, "gate_only": 0, "outline_split": 0}
        self._lock = threading.Lock()
        # a previous daemon's parts on their way (journal.py): released once the laser is past them, unless
        # a window this daemon cut covers them (it measured the part after all)
        self._resumed: list[PartWindow] = []
        self._cut: collections.deque[tuple[int, int]] = collections.deque(maxlen=64)
        self.resumed_measured = 0

    def on_gate(self, blocked: bool, count: int) -> None:
        with self._lock:
            self.tracker.on_gate(blocked, count)

    def advance(self, encoder: int, profile: Profile | None) -> list[PartWindow]:
        """The laser is at `encoder` and saw `profile` (None: no profile from this frame)."""
        closed = self.outlines.add(encoder, profile) if profile is not None else []
        with self._lock:
            if not self.incremental:
                # laser parts become gate-like windows cut at the hard bound, as the gates' are
                if self.virtual:
                    for o in closed:
                        self._laser_window(o)
                ready = self._hard_bound(encoder)
                return ready + self._release(encoder, ready)
            ready = [w for o in closed for w in self._windows(o)]
            ready += self._gate_only(encoder)
            ready += self._release(encoder, ready)
        return ready

    def add_ready(self, windows: list[PartWindow]) -> None:
        """Windows of parts nobody can measure any more (a previous daemon's): handed back by `advance` once
        the laser is past them (published as not measured), unless a window this daemon cuts covers one."""
        with self._lock:
            self._resumed.extend(windows)

    def close_all(self) -> list[PartWindow]:
        """The source ran out (a recording's end): nothing more will come, so every part seen is ready."""
        closed = self.outlines.close_all()
        with self._lock:
            if self.incremental:
                ready = [w for o in closed for w in self._windows(o)]
                ready += self._gate_only(10**15 + self.ready_delay)
                return ready + self._release(10**15 + self.ready_delay, ready)
            if self.virtual:
                for o in closed:
                    self._laser_window(o)
        return self.advance(10**15 + self.ready_delay, None)

    def needed_from(self, encoder: int) -> int:
        """The oldest count a window still open or waiting may need profiles from."""
        with self._lock:
            starts = [w.start for w in self.tracker.waiting]
            if self.tracker.open_since is not None:
                starts.append(self.tracker.open_since + self.tracker.gate_to_laser - self.padding)
            starts += [o.first - self.padding for o in self.outlines.open]
        return min(starts + [encoder - self.padding - self.tracker.gate_to_laser])

    # ---- under self._lock ----

    def _windows(self, o: Outline) -> list[PartWindow]:
        """The windows to cut for a closed outline: its own (`_window`), or, when the entry gate saw two or
        more parts within it, one per gate window. A frame gap is unseen belt, not clear belt (outlines.py), so
        frames missing over the belt between two parts (a starved CPU, a line's lost trigger reports) ran one
        outline on over both: cut as one, its record's centre lay between them, one part had two records and
        its neighbour none (issue 12's soak under load). The gate's windows are where those parts are."""
        if self.virtual:
            return [self._window(o)]
        # a gate window's own span (without its padding) inside the outline: one part the gate saw there
        inside = [w for w in self.tracker.waiting
                  if w.start + self.padding <= o.last and w.end - self.padding >= o.first]
        if len(inside) < 2:
            return [self._window(o)]
        self.disagreements["outline_split"] += 1
        text = (f"the laser's outline at counts {o.first}..{o.last} spanned {len(inside)} parts the entry gate saw "
                f"(frames missing between them?): cut at the gate's windows")
        if self.faults is not None:
            self.faults.add(f"gate/laser disagreement: {text}")
        out = []
        for w in inside:
            self.tracker.take(w)
            out.append(dataclasses.replace(w, review=f"gate/laser disagreement: {text}"))
        return out

    def _window(self, o: Outline) -> PartWindow:
        """The window to cut for a closed outline: its span plus the patch padding each side (the rows past
        the foot are not seen yet: NaN in the cut, which keeps the part whole inside the map)."""
        start, end = o.first - self.padding, o.last + self.padding
        if self.virtual:
            return PartWindow(start, end, o.first, o.last)
        gate = self._match(o, take=True)
        if gate is None:
            text = (f"the laser saw a part at counts {o.first}..{o.last} that the entry gate did not (check the "
                    f"gate's alignment and mcu.gate_to_laser)")
            self._disagree("laser_only", text)
            return PartWindow(start, end, -1, -1, review=f"gate/laser disagreement: {text}")
        return PartWindow(start, end, gate.gate_in, gate.gate_out)

    def _match(self, o: Outline, take: bool) -> PartWindow | None:
        for w in self.tracker.waiting:
            if w.start <= o.last and w.end >= o.first:
                if take:
                    self.tracker.take(w)
                return w
        return None

    def _gate_only(self, encoder: int) -> list[PartWindow]:
        """Gate windows past their hard bound with no laser outline over them: cut anyway (a part the laser's
        outline missed is still measured; the cut finds nothing if the gate saw a speck), and counted."""
        out = []
        if self.virtual:
            return out
        for w in self.tracker.waiting:
            if encoder - self.ready_delay < w.end:
                continue
            if any(o.first <= w.end and o.last >= w.start for o in self.outlines.open):
                continue
            self.tracker.take(w)
            text = (f"the entry gate saw a part (gate counts {w.gate_in}..{w.gate_out}) whose outline the laser did "
                    f"not close; cut at the hard bound")
            self._disagree("gate_only", text)
            # published flagged for review (finish.py), measured or not: a part the gate saw is never dropped
            out.append(dataclasses.replace(w, review=f"gate/laser disagreement: {text}"))
        return out

    def _laser_window(self, o: Outline) -> None:
        """A replay's laser part as a window of its own (no gate), cut at the hard bound like a gate's."""
        self.tracker.on_gate(True, o.first)
        self.tracker.on_gate(False, o.last)

    def _disagree(self, kind: str, text: str) -> None:
        self.disagreements[kind] += 1
        if self.faults is not None:
            self.faults.add(f"gate/laser disagreement: {text}")
        elif self.disagreements[kind] == 1:
            log.warning("gate/laser disagreement: %s", text)

    def _release(self, encoder: int, ready: list[PartWindow]) -> list[PartWindow]:
        self._cut.extend((w.start, w.end) for w in ready)
        out = []
        for w in list(self._resumed):
            m = 0 if w.divert else ESTIMATE_MARGIN_COUNTS      # (a place estimated, not exact)
            if any(a - m <= w.end and b + m >= w.start for a, b in self._cut):
                self._resumed.remove(w)
                self.resumed_measured += 1
            elif any(o.first - m <= w.end and o.last + m >= w.start for o in self.outlines.open):
                continue                      # the laser sees something there now: wait for its window
            elif encoder - self.ready_delay >= w.end + m:
                self._resumed.remove(w)
                out.append(w)
        return out

    def _hard_bound(self, encoder: int) -> list[PartWindow]:
        """Tops lit after their feet: a window is ready only `ready_delay` counts after its end."""
        ready = []
        for w in self.tracker.waiting:
            if encoder - self.ready_delay >= w.end:
                ready.append(w)
                self.tracker.take(w)
        return ready

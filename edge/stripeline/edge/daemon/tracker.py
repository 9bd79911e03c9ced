"""Gate edges to part windows at the laser: the encoder span each part occupies there, ready to cut."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PartWindow:
    start: int          # encoder count when the part's leading edge reaches the laser line (minus padding)
    end: int            # count when its trailing edge has passed the laser (plus padding)
    gate_in: int        # raw gate counts, for the record
    gate_out: int
    review: str | None = None   # why this window's part is doubtful (a gate/laser disagreement), for the record
    unseen: bool = False        # the laser cannot have seen it whole (a previous daemon's): not measured, not cut
    divert: bool = True         # its counts are exact enough to divert it by (False: an estimated place)

    @property
    def centre(self) -> int:
        return (self.start + self.end) // 2


class PartTracker:
    """The entry gate is `gate_to_laser` counts upstream of the laser. Beam blocked at count a and cleared at
    b means the part is under the laser between a + gate_to_laser and b + gate_to_laser. Windows shorter than
    `min_counts` are beam flicker, not parts (counted in `rejected_short`)."""

    def __init__(self, gate_to_laser: int, padding: int = 0, min_counts: int = 3) -> None:
        self.gate_to_laser = int(gate_to_laser)
        self.padding = int(padding)
        self.min_counts = int(min_counts)
        self._open: int | None = None
        self._waiting: list[PartWindow] = []
        self.rejected_short = 0
        self.unpaired_edges = 0

    def on_gate(self, blocked: bool, count: int) -> PartWindow | None:
        if blocked:
            if self._open is not None:
                self.unpaired_edges += 1   # a lost "cleared" edge: keep the newer start
            self._open = int(count)
            return None
        if self._open is None:
            self.unpaired_edges += 1
            return None
        a, b = self._open, int(count)
        self._open = None
        if b - a < self.min_counts:
            self.rejected_short += 1
            return None
        window = PartWindow(a + self.gate_to_laser - self.padding, b + self.gate_to_laser + self.padding, a, b)
        self._waiting.append(window)
        return window

    def take(self, window: PartWindow) -> None:
        """Remove a window the caller has decided to cut (when is the caller's: windows.PartWindows)."""
        self._waiting.remove(window)

    @property
    def open_since(self) -> int | None:
        """Gate count of a part whose beam is blocked right now (None when clear)."""
        return self._open

    @property
    def waiting(self) -> list[PartWindow]:
        return list(self._waiting)

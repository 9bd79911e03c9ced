"""Progress of a long command step: a tqdm bar on a terminal, plain lines otherwise (a log, CI), or nothing."""

from __future__ import annotations

import sys
import time


class Progress:
    """`with Progress("render", total=3) as p: ... p.step("cam1")`: on a terminal a tqdm bar; otherwise one
    line per step on `stream` (stderr), at most one a `every_s` s except the last; `enabled=False`: silent.
    `start(note)` says what the next, slow step is (a plain line at once; the bar's label on a terminal)."""

    def __init__(self, what: str, total: int | None = None, *, enabled: bool = True, stream=None,
                 every_s: float = 1.0, tty: bool | None = None) -> None:
        self.what, self.total, self.enabled = what, total, enabled
        self.stream = sys.stderr if stream is None else stream
        self.every_s = every_s
        self.done = 0
        self._t0 = time.monotonic()
        self._said = -1e9
        self._bar = None
        if enabled and (self.stream.isatty() if tty is None else tty):
            from tqdm import tqdm     # (only for a terminal)

            self._bar = tqdm(total=total, desc=what, file=self.stream, leave=True, dynamic_ncols=True)

    def start(self, note: str) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(note, refresh=True)
        else:
            self._line(f"{note}...")

    def step(self, note: str = "", n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        if self._bar is not None:
            if note:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.update(n)
            if note:
                self._bar.refresh()        # (the step may be the last for a while: show what it was)
            return
        last = self.total is not None and self.done >= self.total
        if last or time.monotonic() - self._said >= self.every_s:
            self._line(note)

    def _line(self, note: str) -> None:
        self._said = time.monotonic()
        count = f"{self.done}/{self.total}" if self.total is not None else f"{self.done}"
        print(f"{self.what}: {count} ({time.monotonic() - self._t0:.0f} s){' ' + note if note else ''}",
              file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

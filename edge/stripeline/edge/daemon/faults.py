"""The station's fault list: each distinct text once with its count and first/last time, bounded, versioned."""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Fault:
    text: str
    count: int          # times it was raised
    first: float        # UNIX time of the first and the newest
    last: float

    def as_dict(self) -> dict:
        return {"text": self.text, "count": self.count, "first": round(self.first, 3), "last": round(self.last, 3)}


class Faults:
    """What is wrong, as text for the dashboard. A fault raised again is counted (count, last time), not listed
    again; at most `keep` distinct texts are kept (the one raised longest ago goes first, counted in
    `dropped`), each cut to MAX_TEXT characters. `version` changes only when the list of texts changes, so
    the details need not be re-sent while a fault merely repeats. Thread-safe: the capture, processing, MCU
    and command threads all add to it."""

    MAX_TEXT = 300

    def __init__(self, keep: int = 32) -> None:
        self.keep = keep
        self._faults: collections.OrderedDict[str, Fault] = collections.OrderedDict()   # by last raised
        self._lock = threading.Lock()
        self.version = 0
        self.dropped = 0          # distinct faults pushed out by newer ones
        self.raised = 0           # distinct faults noted (a repeat of a listed one is counted on it instead)
        self.cleared = 0          # faults resolved because their condition ended

    def add(self, text: str, now: float | None = None) -> bool:
        """Note a fault; True if it is not already listed (the caller may log it once)."""
        text = str(text)
        if len(text) > self.MAX_TEXT:
            text = text[:self.MAX_TEXT - 3] + "..."
        now = time.time() if now is None else now
        with self._lock:
            old = self._faults.pop(text, None)
            if old is not None:
                self._faults[text] = Fault(text, old.count + 1, old.first, now)
                return False
            if len(self._faults) >= self.keep:
                self._faults.popitem(last=False)
                self.dropped += 1
            self._faults[text] = Fault(text, 1, now, now)
            self.version += 1
            self.raised += 1
            return True

    def resolve(self, text: str) -> bool:
        """The condition of fault `text` has ended: it leaves the list. True if it was listed."""
        text = str(text)
        if len(text) > self.MAX_TEXT:
            text = text[:self.MAX_TEXT - 3] + "..."
        with self._lock:
            if self._faults.pop(text, None) is None:
                return False
            self.version += 1
            self.cleared += 1
            return True

    def clear(self) -> None:
        with self._lock:
            if self._faults:
                self.version += 1
            self._faults.clear()

    def entries(self) -> list[Fault]:
        """Each fault with its count and times, in the order they were first raised."""
        with self._lock:
            return sorted(self._faults.values(), key=lambda f: f.first)

    def __iter__(self):
        return iter([f.text for f in self.entries()])

"""The link service's to-do list: restores, event replays, status checks, trigger replays, most urgent first."""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass


@dataclass(frozen=True)
class Repair:
    """One job: `kind` is "restore" (after a reset or reconnect), "event" or "trigger" (ask seq `seq` again;
    `tries` earlier asks went unanswered) or "check" (a status, whose event head shows a lost newest event)."""

    kind: str
    seq: int = 0
    tries: int = 0


class RepairQueue:
    """Most urgent first: a restore, then event replays (the MCU keeps only EVENT_SLOTS events), then status
    checks, then triggers (recomputable for 255 pulses). Its length is bounded by the seqs that can be missing
    (the streams ask for at most the MCU's reach: EVENT_REACH events, TRIGGER_REACH triggers) plus one check: a
    second check is not queued while one waits."""

    RANK = {"restore": 0, "event": 1, "check": 2, "trigger": 3}

    def __init__(self) -> None:
        self._q: queue.PriorityQueue = queue.PriorityQueue()
        self._n = 0                            # arrival order within a rank
        self._lock = threading.Lock()
        self._checks = 0
        self.queued = 0                        # jobs ever queued
        self.peak = 0                          # the most waiting at once

    def put(self, job: Repair) -> None:
        with self._lock:
            if job.kind == "check":
                if self._checks:
                    return
                self._checks += 1
            self._n += 1
            self.queued += 1
            self._q.put((self.RANK[job.kind], self._n, job))
            self.peak = max(self.peak, self._q.qsize())

    def get(self, timeout: float) -> Repair:
        """The most urgent job; queue.Empty if none came within `timeout` s."""
        job = self._q.get(timeout=timeout)[2]
        if job.kind == "check":
            with self._lock:
                self._checks -= 1
        return job

"""One station's alarms as the host knows them: the edge's raised/cleared changes on `alarm`, and the host's own rule,
a station gone silent (no status for `silent_s`)."""

from __future__ import annotations

import collections

MAX_ACTIVE = 64          # alarms active at once per station (one per rule id); more are counted in `overflow`
LOG = 20                 # cleared alarms kept per station for the banner (newest first)
SILENT_ID = "station_silent"


class AlarmBook:
    """Active alarms by id and the last LOG cleared ones; `take(change)` -> the alarm as kept (or None when
    refused as one too many); `silent(now, last_status_t)` -> the change the host's silent rule makes, if any."""

    def __init__(self, station: str, *, silent_s: float = 5.0) -> None:
        self.station = station
        self.silent_s = silent_s
        self.active: dict[str, dict] = {}
        self.cleared: collections.deque = collections.deque(maxlen=LOG)
        self.overflow = 0
        self._changed: dict[str, float] = {}    # id -> station time of the newest change taken (bounded with active)

    def stale(self, alarm_id: str, t: float) -> bool:
        """Whether a report from station time `t` (a status sample listing the active alarms) is older than the
        newest change this book took for that alarm: a status in flight must not raise again what was cleared."""
        return t <= self._changed.get(alarm_id, float("-inf"))

    def take(self, change: dict) -> dict | None:
        alarm = {k: change.get(k) for k in ("id", "state", "severity", "text", "raised", "cleared")}
        alarm["source"] = change.get("source", "station")
        when = change.get("t", alarm["cleared"] if alarm["state"] == "cleared" else alarm["raised"])
        if isinstance(when, (int, float)):
            self._changed[alarm["id"]] = float(when)
            if len(self._changed) > 4 * MAX_ACTIVE:     # forget the oldest ids (runs for months)
                for key in sorted(self._changed, key=self._changed.get)[:MAX_ACTIVE]:
                    self._changed.pop(key)
        if alarm["state"] == "cleared":
            self.active.pop(alarm["id"], None)
            # one entry per id in the log: a flapping rule does not push every other alarm out
            for old in [a for a in self.cleared if a["id"] == alarm["id"]]:
                self.cleared.remove(old)
            self.cleared.appendleft(alarm)
            return alarm
        if alarm["id"] not in self.active and len(self.active) >= MAX_ACTIVE:
            self.overflow += 1
            return None
        self.active[alarm["id"]] = alarm
        return alarm

    def silent(self, now: float, last_status_t: float) -> dict | None:
        """The host-side rule: raised when a station heard before sends no status for silent_s, cleared when
        it speaks again. None when nothing changes."""
        quiet = last_status_t > 0 and now - last_status_t > self.silent_s
        active = SILENT_ID in self.active
        if quiet and not active:
            return self.take({"id": SILENT_ID, "state": "raised", "severity": "fault", "source": "host",
                              "raised": last_status_t + self.silent_s,
                              "text": f"station {self.station} has gone silent: no status for more than "
                                      f"{self.silent_s:g} s; check that its edge daemon runs and that this "
                                      f"host reaches it over the network", "cleared": None})
        if active and not quiet and last_status_t > 0:
            raised = self.active[SILENT_ID]
            return self.take({**raised, "state": "cleared", "cleared": now})
        return None

    def summary(self) -> dict:
        return {"active": sorted(self.active.values(), key=lambda a: a["raised"] or 0.0),
                "cleared": list(self.cleared), "overflow": self.overflow}

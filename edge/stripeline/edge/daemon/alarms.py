"""The station's alarms: health rules over the daemon's status, each raised and cleared with its time and a plain sentence."""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

from stripeline.proto.uart.constants import fault_names


@dataclass(frozen=True)
class AlarmLimits:
    """[alarms] in station.toml: the health rules' thresholds (docs/station.md, "Alarms")."""
    belt_speed_mm_s: float = 0.0       # the belt's set-point; 0: the speed rule is off
    speed_tolerance: float = 0.2       # relative: off by more than this fraction of the set-point
    speed_hold_s: float = 3.0          # ... for this long (the motor's run-up and a ripple are not alarms)
    serial_errors: int = 10            # serial line errors within serial_window_s that raise the alarm
    serial_window_s: float = 60.0
    dropped_frames: int = 5            # frames dropped (capture or processing) within dropped_window_s
    dropped_window_s: float = 60.0
    latency_budget_ms: float = 1000.0  # frame that closed a part's window -> part stored (the demo: 0.2-0.5 s)


@dataclass
class Alarm:
    id: str                     # the rule (and for MCU faults the fault's name): one alarm per id at a time
    severity: str               # "fault" (the station cannot work as set) or "warning" (it works, worse)
    text: str
    raised: float               # UNIX s
    cleared: float | None = None

    def as_dict(self) -> dict:
        return {"id": self.id, "state": "raised" if self.cleared is None else "cleared", "severity": self.severity,
                "text": self.text, "raised": round(self.raised, 3),
                "cleared": None if self.cleared is None else round(self.cleared, 3)}


class _Window:
    """How much a counter rose within the last `span` s. Bounded whatever the span: a sample is kept at most
    every span / KEEP s (the rise is then over a window up to that much longer, never shorter)."""

    KEEP = 1024

    def __init__(self, span: float) -> None:
        self.span = span
        self._step = span / self.KEEP
        self._points: collections.deque[tuple[float, float]] = collections.deque(maxlen=self.KEEP + 2)

    def rise(self, now: float, value: float) -> float:
        if self._points and value < self._points[-1][1]:
            self._points.clear()     # the counter went down: it restarted (an MCU reset); count from here
        if not self._points or now - self._points[-1][0] >= self._step:
            self._points.append((now, value))
        while len(self._points) > 1 and self._points[1][0] <= now - self.span:
            self._points.popleft()
        return max(0.0, value - self._points[0][1])


class _Held:
    """A condition that must hold (or end) for `hold` s before the alarm is raised (or cleared)."""

    def __init__(self, hold: float) -> None:
        self.hold = hold
        self._since: float | None = None    # when the condition last changed from the alarm's state
        self.state = False

    def update(self, now: float, condition: bool) -> bool:
        if condition == self.state:
            self._since = None
        elif self._since is None:
            self._since = now
        elif now - self._since >= self.hold:
            self.state, self._since = condition, None
        return self.state

    def reset(self) -> None:
        self.state, self._since = False, None


class StationAlarms:
    """Evaluates the health rules on each status sample (`watch`, called by the status loop) and sends each
    change, raised or cleared, to `publish` (one dict, proto.payloads.ALARM). The active alarms go into every
    status sample; the newest LOG changes (`alarm_log`) when they change, else every LOG_EVERY_S (as the
    faults' log: not re-sent twice a second). `clock` gives UNIX seconds (tests pass their own)."""

    LOG = 20
    LOG_EVERY_S = 30.0

    def __init__(self, limits: AlarmLimits = AlarmLimits(), *, publish: Callable[[dict], None] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.limits = limits
        self.publish = publish
        self.clock = clock
        self._active: dict[str, Alarm] = {}
        self._log: collections.deque[dict] = collections.deque(maxlen=self.LOG)
        self._serial = _Window(limits.serial_window_s)
        self._dropped = _Window(limits.dropped_window_s)
        self._speed = _Held(limits.speed_hold_s)
        self._latency_seen = None          # the newest part count whose latency was judged
        self._latency_high = False
        self._log_sent = None              # clock time the log last went into a status sample
        self.seq = 0
        self.raised = 0
        self.publish_errors = 0
        self._lock = threading.Lock()

    def watch(self, status: dict) -> dict:
        """Judge one status sample; returns it with `alarms` (the active ones) and, on a change or every
        LOG_EVERY_S, `alarm_log` added."""
        now = self.clock()
        with self._lock:
            wanted = self._rules(status, now)
            changes = []
            for key, (severity, text) in wanted.items():
                alarm = self._active.get(key)
                if alarm is None:
                    alarm = self._active[key] = Alarm(key, severity, text, now)
                    self.raised += 1
                    changes.append(alarm.as_dict())
                else:
                    alarm.text = text       # (the figures in it move; the alarm stays the same one)
            for key in [k for k in self._active if k not in wanted]:
                alarm = self._active.pop(key)
                alarm.cleared = now
                changes.append(alarm.as_dict())
            out = []
            for change in changes:
                self.seq += 1
                change = {**change, "t": round(now, 3), "seq": self.seq}
                self._log.append(change)
                out.append(change)
            active = [a.as_dict() for a in sorted(self._active.values(), key=lambda a: a.raised)]
            extra = {"alarms": active}
            if out or self._log_sent is None or now - self._log_sent >= self.LOG_EVERY_S:
                self._log_sent = now
                extra["alarm_log"] = list(self._log)
        for change in out:
            self._send(change)
        return {**status, **extra}

    def active(self) -> list[dict]:
        with self._lock:
            return [a.as_dict() for a in self._active.values()]

    def _send(self, change: dict) -> None:
        if self.publish is None:
            return
        try:
            self.publish(change)
        except Exception:   # a closing session must not stop the rules; the change is in status too
            self.publish_errors += 1

    # ---- the rules: status -> {id: (severity, sentence)} of what is wrong now ----

    def _rules(self, st: dict, now: float) -> dict[str, tuple[str, str]]:
        lim = self.limits
        out: dict[str, tuple[str, str]] = {}
        c = st.get("counters") or {}
        mcu = st.get("mcu") or None
        if mcu is not None:
            if mcu.get("silent"):
                out["mcu_silent"] = ("fault", "the conveyor MCU is silent (no status or answer): the station takes no "
                                              "parts; check its power and cable")
            latched = mcu.get("faults_latched")
            if isinstance(latched, int) and not mcu.get("silent"):
                for name in fault_names(latched):
                    out[f"mcu_fault:{name}"] = ("fault", _MCU_FAULT_TEXT.get(name, f"the MCU reports fault '{name}': "
                                                                              f"the belt is stopped until it is cleared"))
        errors = c.get("serial_errors", 0)
        rise = self._serial.rise(now, errors)
        if rise >= lim.serial_errors:
            out["serial_errors"] = ("warning", f"{rise:.0f} serial line errors in the last {lim.serial_window_s:g} s "
                                               f"(alarm at {lim.serial_errors}; {errors:.0f} in all): check the "
                                               f"MCU cable, its screening and ground")
        dropped = c.get("dropped_capture", 0) + c.get("dropped_processing", 0)
        rise = self._dropped.rise(now, dropped)
        if rise >= lim.dropped_frames:
            out["dropped_frames"] = ("warning", f"{rise:.0f} camera frames dropped in the last "
                                                f"{lim.dropped_window_s:g} s (alarm at {lim.dropped_frames}): parts "
                                                f"may be measured with gaps; the edge computer is too slow or busy")
        speed = st.get("belt_speed_mm_s")
        motor_on = mcu.get("motor_on") if mcu is not None else None
        if lim.belt_speed_mm_s > 0 and isinstance(speed, (int, float)) and motor_on:
            off = (speed - lim.belt_speed_mm_s) / lim.belt_speed_mm_s
            if self._speed.update(now, abs(off) > lim.speed_tolerance):
                out["belt_speed"] = ("warning", f"belt speed {speed:.1f} mm/s is {abs(off) * 100:.0f}% "
                                                f"{'below' if off < 0 else 'above'} its set-point "
                                                f"{lim.belt_speed_mm_s:g} mm/s (more than "
                                                f"{lim.speed_tolerance * 100:g}% off for {lim.speed_hold_s:g} s): "
                                                f"check the belt for a load, slip or a worn drive")
        else:
            self._speed.reset()        # a stopped belt is not off its set-point
        parts = c.get("parts", 0)
        if parts != self._latency_seen:            # judged once per new part: its own latency
            self._latency_seen = parts
            self._latency_high = parts > 0 and c.get("last_latency_ms", 0.0) > lim.latency_budget_ms
        if self._latency_high:
            out["latency"] = ("warning", f"the newest part took {c.get('last_latency_ms', 0.0):.0f} ms from its "
                                         f"last frame to stored (budget {lim.latency_budget_ms:g} ms): its reject "
                                         f"may come too late")
        return out


_MCU_FAULT_TEXT = {
    "jam": "the MCU reports a belt jam (the encoder stopped while the motor ran): the belt is stopped; clear the "
           "belt, then start it again (cmd/start)",
    "heartbeat lost": "the MCU stopped the belt: the edge's heartbeat was lost (the edge was slow or hung); it "
                      "restarts by itself once the edge answers, if auto_recover is on",
}

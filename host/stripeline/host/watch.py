"""`stripeline host watch`: the dashboard's live picture as lines in a terminal."""

from __future__ import annotations

import json
import queue
import sys
import time

from .model import HostModel


def _json_line(obj: dict) -> str:
    """Strict JSON (a non-finite number, e.g. an unseen height, becomes null)."""
    return json.dumps(_finite(obj), default=str, allow_nan=False)


def _finite(value):
    if isinstance(value, float) and value != value or value in (float("inf"), float("-inf")):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def format_part(station: str, p: dict) -> str:
    return (f"{station:>10} #{p.get('seq', '?'):<5} {p.get('class', '?'):<12} {p.get('decision', '?'):<4} "
            f"max {p.get('max_height_mm', float('nan')):6.2f} mm  vol {p.get('volume_mm3', float('nan')):8.0f} mm3  "
            f"p {p.get('probability', float('nan')):.2f}  id {p.get('id', '')}")


def format_status(v) -> str:
    s = v.last_status
    c = s.get("counters", {})
    state = "ONLINE " if v.online else "OFFLINE"
    faults = ",".join(s.get("faults", [])) or "none"
    counts = " ".join(f"{k}={n}" for k, n in sorted(v.counts.items()))
    return (f"{v.station:>10} {state} speed {s.get('belt_speed_mm_s', 0):6.1f} mm/s  frames {c.get('frames_captured', 0)} "
            f"drop cap/proc {c.get('dropped_capture', 0)}/{c.get('dropped_processing', 0)}  "
            f"gaps {c.get('trigger_gaps', 0)}  serial err {c.get('serial_errors', 0)}  "
            f"lat max {c.get('max_latency_ms', 0):.0f} ms  faults {faults}  | {counts} "
            f"pass {v.decisions.get('pass', 0)} fail {v.decisions.get('fail', 0)}")


def watch(model: HostModel, duration: float | None = None, out=sys.stdout, status_every: float = 2.0, *,
          quiet_after: float = 5.0, err=None, as_json: bool = False) -> int:
    """Print parts and station health until `duration` ends (None: until Ctrl-C). Says on `err` (stderr) once
    no station has been heard for `quiet_after` s; returns 1 if the time ran out with no station heard.
    `as_json`: each line a JSON object instead, {"type": "part"|"alive"|"status", "station", ...}."""
    if as_json:
        formats = {"part": lambda st, p: _json_line({"type": "part", "station": st, "part": p}),
                   "status": lambda v: _json_line({"type": "status", "station": v.station, "online": v.online,
                                                   "status": v.last_status, "counts": dict(v.counts),
                                                   "decisions": dict(v.decisions)})}
    else:
        formats = {"part": format_part, "status": format_status}
    err = sys.stderr if err is None else err
    events: queue.Queue = queue.Queue()
    quiet_at = time.monotonic() + quiet_after
    model.listeners.append(events.put)
    end = None if duration is None else time.monotonic() + duration
    next_status = time.monotonic() + status_every
    refused_shown = 0
    try:
        while end is None or time.monotonic() < end:
            try:
                ev = events.get(timeout=0.2)
            except queue.Empty:
                ev = None
            if ev is not None and ev["type"] == "part":
                print(formats["part"](ev["station"], ev["part"]), file=out, flush=True)
            elif ev is not None and ev["type"] == "alive":
                print(_json_line({"type": "alive", "station": ev["station"], "online": ev["online"]}) if as_json else
                      f"{ev['station']:>10} {'came online' if ev['online'] else 'went OFFLINE'}", file=out, flush=True)
            if quiet_at is not None and time.monotonic() >= quiet_at:
                quiet_at = None
                if not model.stations:
                    print(f"host watch: no station has answered in {quiet_after:g} s (is the edge running, and "
                          f"the -e endpoint right?)", file=err, flush=True)
            if time.monotonic() >= next_status:
                next_status += status_every
                for v in list(model.stations.values()):
                    print(formats["status"](v), file=out, flush=True)
                refused = sum(model.refused.values())
                if refused > refused_shown and not as_json:
                    refused_shown = refused
                    print(f"{'':>10} refused {refused} malformed messages; last: {model.last_refusal}", file=out, flush=True)
    finally:
        model.listeners.remove(events.put)
    return 0 if model.stations else 1

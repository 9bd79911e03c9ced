"""`stripeline host watch`: the dashboard's live picture as lines in a terminal."""

from __future__ import annotations

import queue
import sys
import time

from .model import HostModel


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
          quiet_after: float = 5.0, err=None) -> int:
    """Print parts and station health until `duration` ends (None: until Ctrl-C). Says on `err` (stderr) once
    no station has been heard for `quiet_after` s; returns 1 if the time ran out with no station heard."""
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
                print(format_part(ev["station"], ev["part"]), file=out, flush=True)
            elif ev is not None and ev["type"] == "alive":
                print(f"{ev['station']:>10} {'came online' if ev['online'] else 'went OFFLINE'}", file=out, flush=True)
            if quiet_at is not None and time.monotonic() >= quiet_at:
                quiet_at = None
                if not model.stations:
                    print(f"host watch: no station has answered in {quiet_after:g} s (is the edge running, and "
                          f"the -e endpoint right?)", file=err, flush=True)
            if time.monotonic() >= next_status:
                next_status += status_every
                for v in list(model.stations.values()):
                    print(format_status(v), file=out, flush=True)
                refused = sum(model.refused.values())
                if refused > refused_shown:
                    refused_shown = refused
                    print(f"{'':>10} refused {refused} malformed messages; last: {model.last_refusal}", file=out, flush=True)
    finally:
        model.listeners.remove(events.put)
    return 0 if model.stations else 1

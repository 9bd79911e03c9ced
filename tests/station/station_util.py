"""Helpers for the station tests: waiting on conditions and a minimal publishing edge."""

import time

from stripeline.edge.publish import StationPublisher

TOKEN = "test-token-123"


def wait_for(predicate, timeout=10.0, step=0.02):
    """Poll until predicate() is truthy; returns its value or None at the deadline (the assert is the caller's)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    return None


def edge_publisher(session, station, store, commands=None):
    calls = []

    def cmd(name):
        def run(request):
            calls.append((name, request))
            return {"done": name}
        return run

    pub = StationPublisher(session, station, store, token=TOKEN, config=lambda: {"station": station},
                           calibration=lambda: {"image_size": [752, 480]},
                           status=lambda: {"belt_speed_mm_s": 120.0, "counters": {"frames_captured": 1}},
                           commands=commands or {n: cmd(n) for n in ("start", "stop", "recipe")},
                           status_period=0.2)
    pub.calls = calls
    return pub.start()

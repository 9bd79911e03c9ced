"""Helpers for the station tests: waiting on conditions and a minimal publishing edge."""

import time

from stripeline.edge.publish import PartPublisher, StationServer

TOKEN = "test-token-0123456789"


def wait_for(predicate, timeout=10.0, step=0.02):
    """Poll until predicate() is truthy; returns its value or None at the deadline (the assert is the caller's)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    return None


class EdgeOnZenoh:
    """A station's Zenoh side with no daemon behind it: the part publisher and the status/command server
    (fixed status; each command only records its call in `calls`)."""

    def __init__(self, session, station, store, commands=None):
        self.calls = []
        self.parts = PartPublisher(session, station, store).start()
        self.server = StationServer(
            session, station, self.parts, token=TOKEN, config=lambda: {"station": station},
            calibration=lambda: {"image_size": [752, 480]},
            status=lambda: {"belt_speed_mm_s": 120.0, "counters": {"frames_captured": 1}},
            commands=commands or {n: self._recorder(n) for n in ("start", "stop", "recipe")},
            status_period=0.2).start()

    def _recorder(self, name):
        def run(request):
            self.calls.append((name, request))
            return {"done": name}
        return run

    def notify(self):
        self.parts.notify()

    @property
    def has_subscribers(self):
        return self.parts.has_subscribers

    def close(self):
        self.server.close()
        self.parts.close()


def edge_publisher(session, station, store, commands=None):
    return EdgeOnZenoh(session, station, store, commands)


def close_all(*things):
    """Close each thing in order (Zenoh sessions through close_session, with its bound), every one of them even when
    one fails: a test's ending must not leave a session on its port for the next test. The first error is raised."""
    import zenoh

    from stripeline.proto.session import close_session

    first = None
    for thing in things:
        try:
            close_session(thing) if isinstance(thing, zenoh.Session) else thing.close()
        except Exception as exc:  # noqa: BLE001 - closing the rest matters more; the first is raised below
            first = first or exc
    if first is not None:
        raise first


class SpanPipeline:
    """A stand-in laser pipeline for the part-end tests: a profile is the list of count spans it sees high (empty:
    clear belt, all of it seen)."""

    def part_spans(self, profile, gap):
        return list(profile)

    def clear_of(self, profile, a, b):
        return not any(lo <= b and hi >= a for lo, hi in profile)

    def live(self, profile):
        return [0.0] * 10

"""A daemon restarted on the same store (issue 12 item 8, the store's half): the parts still pending delivery
go out once someone listens, seq continues where it stopped, and each part keeps its uid across the restart."""

import json
import sys
import threading
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from station_util import wait_for  # noqa: E402
from test_station_daemon_core import GATE_TO_LASER, HeightPipeline, ScriptedMcu, config  # noqa: E402

from stripeline.edge.camera.rendered import RenderedSource  # noqa: E402
from stripeline.edge.daemon.core import EdgeDaemon  # noqa: E402
from stripeline.edge.publish import PartPublisher  # noqa: E402
from stripeline.edge.store import PartStore  # noqa: E402
from stripeline.proto.session import close_session, open_session  # noqa: E402


def run_parts(daemon, source, heights, start_count):
    """Gate windows with one part each, frames every 4 counts; returns the count reached."""
    n, c = 0, start_count
    for h in heights:
        daemon.on_gate(True, c)
        for k in range(c, c + 200, 4):
            daemon.belt.note(k * 1e-3, k)
            lit = c + GATE_TO_LASER <= k <= c + 60 + GATE_TO_LASER
            source.trigger(n, h if lit else 0.0, [])
            daemon.on_trigger(n, k)
            n += 1
            if k == c + 60:
                daemon.on_gate(False, k)
            if k % 32 == 0:
                threading.Event().wait(0.002)
        c += 200
    for k in range(c, c + 400, 4):          # belt runs on so the last window is cut
        daemon.belt.note(k * 1e-3, k)
        source.trigger(n, 0.0, [])
        daemon.on_trigger(n, k)
        n += 1
    return c + 400


def test_restart_delivers_pending_parts_and_continues_seq(tmp_path):
    port = 17571
    path = tmp_path / "s.sqlite"
    edge = open_session(listen=[f"tcp/127.0.0.1:{port}"])
    # first run: nobody listens, so its parts stay pending in the store
    store = PartStore(path, "core1")
    publisher = PartPublisher(edge, "core1", store).start()
    source = RenderedSource(lambda pos, _: np.full((4, 4), pos, np.float32), queue_size=10_000)
    daemon = EdgeDaemon(config(queue_frames=10_000), source, HeightPipeline(), store, publisher,
                        mcu=ScriptedMcu()).start()
    run_parts(daemon, source, [3.0, 6.0, 9.0], 1000)
    assert daemon.drain() and wait_for(lambda: daemon.counters.parts == 3, 10)
    daemon.stop()
    publisher.close()
    first = store.since(0)
    store.close()
    assert [p.seq for p in first] == [1, 2, 3] and all(p.delivered is None for p in first)

    # second run on the same file: a new boot id; a host appears and gets the old parts, then the new ones
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    got = []
    sub = host.declare_subscriber("stripeline/core1/part", lambda s: got.append(json.loads(s.payload.to_string())))
    store = PartStore(path, "core1")
    publisher = PartPublisher(edge, "core1", store).start()
    try:
        assert wait_for(lambda: len(got) >= 3, 10), got
        source = RenderedSource(lambda pos, _: np.full((4, 4), pos, np.float32), queue_size=10_000)
        daemon = EdgeDaemon(config(queue_frames=10_000), source, HeightPipeline(), store, publisher,
                            mcu=ScriptedMcu()).start()
        run_parts(daemon, source, [4.0, 7.0], 5000)
        assert daemon.drain() and wait_for(lambda: len(got) >= 5, 10), got
        daemon.stop()
        assert [p["seq"] for p in got] == [1, 2, 3, 4, 5]
        assert [p["uid"] for p in got[:3]] == [p.record["uid"] for p in first]
        assert len({p["uid"] for p in got}) == 5
        boots = [p["boot_id"] for p in got]
        assert boots[0] == boots[2] != boots[3] == boots[4] == store.boot_id
        assert store.pending_count() == 0
    finally:
        publisher.close()
        store.close()
        sub.undeclare()
        close_session(host)
        close_session(edge)

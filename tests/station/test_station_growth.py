"""A station that runs for months (issue 12, items 7 and 9): every list and queue bounded with a counted
overflow, the store's retention by age and size, and a full disk that loses no part and delays no reject."""

import os
import sqlite3
import stat
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_station_daemon_core import HeightPipeline, ScriptedMcu, config  # noqa: E402

from stripeline.edge.camera.rendered import RenderedSource  # noqa: E402
from stripeline.edge.daemon.core import EdgeDaemon  # noqa: E402
from stripeline.edge.daemon.finish import PartFinisher  # noqa: E402
from stripeline.edge.daemon.processing import Processor  # noqa: E402
from stripeline.edge.daemon.health import Belt, Counters  # noqa: E402
from stripeline.edge.daemon.faults import Faults  # noqa: E402
from stripeline.edge.daemon.tracker import PartWindow  # noqa: E402
from stripeline.edge.store import PartStore, StoreLimits  # noqa: E402

FULL = sqlite3.OperationalError("database or disk is full")


def disk_full(store, monkeypatch):
    """Make every write of `store` fail as SQLite does on a full disk; returns the switch to lift it."""
    real = store._write
    state = {"full": True}

    def write(part):
        if state["full"]:
            raise FULL
        real(part)
    monkeypatch.setattr(store, "_write", write)
    return state


# ---- store: file mode, retention, budget --------------------------------------------------------------------

def test_store_file_and_its_wal_are_owner_only(tmp_path):
    old = os.umask(0o022)
    try:
        with PartStore(tmp_path / "p.sqlite", "g1") as store:
            store.add({"class": "a", "decision": "pass"})
            modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
    finally:
        os.umask(old)
    assert modes["p.sqlite"] == 0o600 and modes.get("p.sqlite-wal", 0o600) == 0o600, modes
    # a store file left world-readable by an older version is closed to others when opened
    old_file = tmp_path / "old.sqlite"
    sqlite3.connect(old_file).close()
    old_file.chmod(0o644)
    PartStore(old_file, "g1").close()
    assert stat.S_IMODE(old_file.stat().st_mode) == 0o600


def test_retention_deletes_old_delivered_parts_and_never_undelivered_ones(tmp_path):
    h = 3600.0
    now = 1_000_000.0
    with PartStore(tmp_path / "p.sqlite", "g1", limits=StoreLimits(keep_hours=24, min_keep_hours=8)) as store:
        for age_h, delivered in ((30, True), (30, False), (25, True), (10, True), (1, True), (1, False)):
            part = store.add({"class": "a", "decision": "pass", "age": age_h}, t=now - age_h * h)
            if delivered:
                store.mark_delivered(part.seq)
        assert store.prune(now) == 2
        left = [(p.record["age"], p.delivered is not None) for p in store.since(0)]
        assert left == [(30, False), (10, True), (1, True), (1, False)]
        assert store.stats()["parts_pruned"] == 2


def test_size_budget_prunes_the_oldest_delivered_but_keeps_a_shift(tmp_path):
    h = 3600.0
    now = 2_000_000.0
    hm = np.zeros((40, 50), np.float32)          # 8 KB a part
    limits = StoreLimits(keep_hours=1000, min_keep_hours=8, max_mb=0.3, min_free_mb=0)
    with PartStore(tmp_path / "p.sqlite", "g1", limits=limits) as store:
        for i in range(30):                       # 30 parts, 20 h .. 1 h old, all delivered
            part = store.add({"class": "a", "decision": "pass", "i": i}, hm, {}, t=now - (20 - i * 19 / 29) * h)
            assert part.durable, store.problem
            store.mark_delivered(part.seq)
        before = store.stats()["store_bytes"]
        assert before > 0.2e6
        store.limits = StoreLimits(keep_hours=1000, min_keep_hours=8, max_mb=0.1, min_free_mb=0)
        store.prune(now)
        left = [p for p in store.since(0)]
        ages = [(now - p.record["t"]) / h for p in left]
        # the budget cannot be met without touching the last 8 hours: those stay, everything older went
        assert min(ages) >= 0.9 and max(ages) <= 8.0
        assert all(p.record["i"] >= 17 for p in left)


# ---- disk full: held in memory, published anyway, retried, counted ------------------------------------------

def test_a_part_the_disk_refuses_is_held_published_and_written_later(tmp_path, monkeypatch):
    with PartStore(tmp_path / "p.sqlite", "g1", limits=StoreLimits(hold_parts=3)) as store:
        ok = store.add({"class": "a", "decision": "pass"})
        full = disk_full(store, monkeypatch)
        held = [store.add({"class": "a", "decision": "pass", "n": n}) for n in range(2)]
        assert ok.durable and not any(p.durable for p in held)
        assert "disk is full" in store.problem
        # the publisher sees held parts like stored ones, in seq order, and can mark them delivered
        assert [p.seq for p in store.pending()] == [1, 2, 3] and store.pending_count() == 3
        store.mark_delivered(2)
        assert [p.seq for p in store.pending()] == [1, 3] and store.last().seq == 3
        assert store.retry_held() == 2                    # still full: nothing written, nothing lost
        full["full"] = False
        assert store.retry_held() == 0 and store.problem is None
        assert store.stats()["store_failures"] == 2 and store.stats()["parts_lost"] == 0
    with PartStore(tmp_path / "p.sqlite", "g1") as store:    # they are on disk now, with their own seq
        rows = store.since(0)
        assert [p.seq for p in rows] == [1, 2, 3] and [p.record.get("n") for p in rows] == [None, 0, 1]
        assert [p.delivered is not None for p in rows] == [False, True, False]
        assert store.add({"class": "a", "decision": "pass"}).seq == 4


def test_the_memory_hold_is_bounded_and_its_overflow_counted(tmp_path, monkeypatch):
    with PartStore(tmp_path / "p.sqlite", "g1", limits=StoreLimits(hold_parts=4)) as store:
        disk_full(store, monkeypatch)
        for n in range(10):
            store.add({"class": "a", "decision": "pass"})
            store.mark_delivered(n + 1) if n < 3 else None
        s = store.stats()
        assert s["parts_held"] == 4 and s["parts_lost"] == 6
        # the delivered ones went first: the undelivered newest are what is left
        assert [p.seq for p in store.pending()] == [7, 8, 9, 10]
    assert store.counts["parts_lost"] == 10     # closing with the disk still full: the held ones are said lost


def test_a_store_over_its_budget_refuses_before_writing(tmp_path):
    limits = StoreLimits(max_mb=0.05, min_free_mb=0)
    with PartStore(tmp_path / "p.sqlite", "g1", limits=limits) as store:
        hm = np.zeros((50, 50), np.float32)        # 10 KB a part: 50 KB holds a few
        parts = [store.add({"class": "a", "decision": "pass"}, hm, {}) for _ in range(8)]
        assert parts[0].durable and not parts[-1].durable
        assert "store.max_mb" in store.problem
        assert store.stats()["store_bytes"] <= 0.05e6


# ---- the finisher: reject before store, fault and counts when the store refuses ------------------------------

class OnePart:
    """Pipeline stand-in whose cut always finds one failing part."""
    def cut(self, start, end):
        return [({"class": "tall", "decision": "fail", "max_height_mm": 9.0}, np.ones((3, 3), np.float32),
                 {"pitch_mm": [1, 1]})]


class RecordingSink:
    def __init__(self):
        self.notified = 0

    def notify(self):
        self.notified += 1

    def publish_profile(self, encoder, profile):
        pass


def test_a_failing_part_is_diverted_even_when_the_disk_is_full(tmp_path, monkeypatch):
    store = PartStore(tmp_path / "p.sqlite", "g1")
    disk_full(store, monkeypatch)
    mcu = ScriptedMcu()
    counters, faults, belt = Counters(), Faults(), Belt(1.0)
    mcu.daemon = type("D", (), {"belt": belt})()
    sink = RecordingSink()
    finisher = PartFinisher(OnePart(), store, sink, mcu, 400, counters, faults, belt)
    for i in range(8):
        finisher.finish(PartWindow(100 * i, 100 * i + 50, 100 * i, 100 * i + 50), None)
    assert [at for at, _ in mcu.rejects] == [100 * i + 25 + 400 for i in range(8)]
    assert counters.parts == 8 and counters.rejects_scheduled == 8 and counters.dropped_processing == 0
    assert sink.notified == 8 and [p.seq for p in store.pending()] == list(range(1, 9))  # published anyway
    text = " ".join(faults)
    assert "part store" in text and "disk is full" in text
    assert finisher.tallies()["store_failures"] == 8
    store.limits = type(store.limits)(hold_parts=4)
    finisher.finish(PartWindow(900, 950, 900, 950), None)
    assert store.stats()["parts_lost"] >= 1 and any("parts lost" in f for f in faults)
    store.close()


def test_the_reject_is_scheduled_before_the_part_is_stored(tmp_path):
    order = []

    class Store(PartStore):
        def add(self, *a, **k):
            order.append("store")
            return super().add(*a, **k)

    class Mcu(ScriptedMcu):
        def schedule_reject(self, count):
            order.append("reject")

    belt = Belt(1.0)
    PartFinisher(OnePart(), Store(":memory:", "g1"), None, Mcu(), 400, Counters(), Faults(), belt).finish(
        PartWindow(0, 50, 0, 50), None)
    assert order == ["reject", "store"]


# ---- faults: bounded, counted, first/last time ---------------------------------------------------------------

def test_faults_count_repeats_with_first_and_last_time_and_stay_bounded():
    faults = Faults(keep=8)
    assert faults.add("jam", now=10.0) and not faults.add("jam", now=12.5)
    entry = faults.entries()[0]
    assert (entry.text, entry.count, entry.first, entry.last) == ("jam", 2, 10.0, 12.5)
    version = faults.version
    faults.add("jam", now=13.0)
    assert faults.version == version            # a repeat is counted, not a change of the list
    for i in range(10_000):
        faults.add(f"reject for part {i} too late", now=20.0 + i)
    assert len(list(faults)) == 8 and faults.dropped == 10_000 + 1 - 8
    assert faults.add("x" * 100_000) and max(len(t) for t in faults) <= Faults.MAX_TEXT
    version = faults.version
    assert faults.resolve("x" * 100_000) and not faults.resolve("never raised")
    assert faults.version == version + 1 and faults.cleared == 1 and faults.raised == 10_002


def test_status_resends_the_fault_details_only_when_they_change(tmp_path):
    store = PartStore(tmp_path / "s.sqlite", "core1")
    daemon = EdgeDaemon(config(), RenderedSource(lambda pos, _: np.zeros((2, 2), np.float32)), HeightPipeline(),
                        store, mcu=ScriptedMcu())
    daemon.on_fault("MCU fault: jam")
    first = daemon.status()
    assert first["faults"] == ["MCU fault: jam"] and first["fault_log"][0]["count"] == 1
    for _ in range(5):
        daemon.on_fault("MCU fault: jam")
    again = daemon.status()
    assert again["faults"] == ["MCU fault: jam"] and "fault_log" not in again
    daemon.on_fault("MCU fault: belt slip")
    changed = daemon.status()
    assert [f["text"] for f in changed["fault_log"]] == ["MCU fault: jam", "MCU fault: belt slip"]
    assert changed["fault_log"][0]["count"] == 6
    store.close()


# ---- queues and lists of the daemon ---------------------------------------------------------------------------

def test_results_stay_bounded_over_many_parts(tmp_path):
    store = PartStore(":memory:", "g1")
    finisher = PartFinisher(OnePart(), store, None, None, 0, Counters(), Faults(), Belt(1.0), keep=50)
    for i in range(500):
        finisher.finish(PartWindow(i, i + 5, i, i + 5), None)
    assert len(finisher.results) == 50 and finisher.results[-1].record["seq"] == 500


def test_frames_waiting_for_their_count_are_bounded_and_counted(tmp_path):
    """A camera that keeps sending while the MCU's trigger reports stop: frames wait for their count for at
    most PAIRING_WAIT_S, and never more than a bounded number of them (images are large)."""
    store = PartStore(":memory:", "g1")
    source = RenderedSource(lambda pos, _: np.zeros((4, 4), np.float32), queue_size=100_000)
    daemon = EdgeDaemon(config(queue_frames=100_000), source, HeightPipeline(), store, mcu=ScriptedMcu())
    daemon.processor.PAIRING_WAIT_S = 60.0
    daemon.processor.MAX_WAITING = 50
    daemon.start()
    try:
        for n in range(400):
            source.trigger(n, 0.0, [])
        deadline = time.monotonic() + 10
        while daemon.capture.frames.qsize() and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
        c = daemon.status()["counters"]
        assert c["frames_unpaired_overflow"] >= 400 - 50 - 1
        assert c["dropped_processing"] >= 400 - 50 - 1
        assert any("no encoder count" in f for f in daemon.faults)
    finally:
        daemon.stop()


def test_a_gate_stuck_blocked_does_not_keep_profiles_for_ever(tmp_path):
    """Debris in the entry gate's beam opens a window that never closes: the profiles it would need are
    freed anyway beyond the longest part (processing.max_part_mm), and a fault says so."""

    class Forgetting(HeightPipeline):
        def __init__(self):
            super().__init__()
            self.forgot = []

        def forget_before(self, count):
            self.forgot.append(count)
            return 0

    store = PartStore(":memory:", "g1")
    pipeline = Forgetting()
    source = RenderedSource(lambda pos, _: np.zeros((4, 4), np.float32), queue_size=100_000)
    cfg = config(queue_frames=100_000, max_part_mm=200.0)
    daemon = EdgeDaemon(cfg, source, pipeline, store, mcu=ScriptedMcu(), mm_per_count=0.1).start()
    try:
        daemon.on_gate(True, 0)                 # blocked, never cleared
        for n in range(2000):
            daemon.on_trigger(n, 4 * n)
            source.trigger(n, 0.0, [])
        assert daemon.drain()
    finally:
        daemon.stop()
    last = 4 * 1999
    assert pipeline.forgot and pipeline.forgot[-1] >= last - 2000 - 4 * Processor.FORGET_EVERY
    assert any("max_part_mm" in f for f in daemon.faults)


def test_disk_full_station_publishes_every_part_diverts_every_failing_one_and_writes_them_later(
        tmp_path, monkeypatch):
    """Issue 12 item 9 end to end: the daemon, the publisher and a subscriber over Zenoh, the store's disk full."""
    import json

    from station_util import wait_for
    from test_station_restart import run_parts

    from stripeline.edge.publish import PartPublisher
    from stripeline.proto.session import close_session, open_session

    port = 17573
    edge = open_session(listen=[f"tcp/127.0.0.1:{port}"])
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    got = []
    sub = host.declare_subscriber("stripeline/core1/part", lambda s: got.append(json.loads(s.payload.to_string())))
    store = PartStore(tmp_path / "s.sqlite", "core1")
    full = disk_full(store, monkeypatch)
    publisher = PartPublisher(edge, "core1", store).start()
    mcu = ScriptedMcu()
    source = RenderedSource(lambda pos, _: np.full((4, 4), pos, np.float32), queue_size=10_000)
    daemon = EdgeDaemon(config(queue_frames=10_000), source, HeightPipeline(), store, publisher, mcu=mcu).start()
    try:
        heights = [3.0, 9.0, 6.0, 9.5, 4.0, 8.5, 2.0, 9.75]        # > 8 mm fails (float32-exact)
        assert wait_for(lambda: publisher.has_subscribers, 5)
        run_parts(daemon, source, heights, 1000)
        assert daemon.drain() and wait_for(lambda: len(got) >= 8, 10), got
        status = daemon.status()
        assert [p["seq"] for p in got] == list(range(1, 9))
        assert [p["max_height_mm"] for p in got] == heights
        assert len(mcu.rejects) == 4 and all(now < at for at, now in mcu.rejects)
        assert status["counters"]["store_failures"] == 8 and status["counters"]["parts_lost"] == 0
        assert status["counters"]["parts_held"] == 8
        assert any("part store" in f and "disk is full" in f for f in status["faults"])
        full["full"] = False                            # room again: the next tick writes them
        assert wait_for(lambda: daemon.status()["counters"]["parts_held"] == 0, 10)
    finally:
        daemon.stop()
        publisher.close()
        sub.undeclare()
        close_session(host)
        close_session(edge)
    rows = store.since(0)
    assert [p.seq for p in rows] == list(range(1, 9)) and all(p.delivered is not None for p in rows)
    store.close()


def test_the_processing_loop_runs_retention_and_retries_held_parts(tmp_path, monkeypatch):
    store = PartStore(tmp_path / "p.sqlite", "g1", limits=StoreLimits(keep_hours=8, min_keep_hours=8))
    old = store.add({"class": "a", "decision": "pass"}, t=time.time() - 9 * 3600)
    store.mark_delivered(old.seq)
    full = disk_full(store, monkeypatch)
    finisher = PartFinisher(OnePart(), store, None, None, 0, Counters(), Faults(), Belt(1.0))
    finisher.finish(PartWindow(0, 50, 0, 50), None)
    assert store.stats()["parts_held"] == 1
    full["full"] = False
    finisher.tick(now=1e9)                      # both due: the held part is written, the old one pruned
    s = store.stats()
    assert s["parts_held"] == 0 and s["parts_pruned"] == 1
    assert [p.seq for p in store.since(0)] == [2]
    store.close()

"""The colour head never holds up the laser head: with the colour head's processing stuck, the laser's rejects are
all scheduled in time, shots beyond the bounded queue are dropped and counted, every part is still published
(colour missing, with the reason) within the bound, and shots that come late are not published twice.
The laser pipeline is test_station_daemon_core's stand-in; the colour head's reconstruction is held by the test."""

import threading

import numpy as np

from stripeline.edge.camera.rendered import RenderedSource
from stripeline.edge.daemon.colour_head import ColourHead, ColourShot
from stripeline.edge.daemon.config import StationConfig
from stripeline.edge.daemon.core import EdgeDaemon
from stripeline.edge.parts.recipe import HeadSettings
from stripeline.edge.store import PartStore

from station_util import wait_for
from test_station_daemon_core import GATE_TO_LASER, REJECT_OFFSET, HeightPipeline, ScriptedMcu

LASER_TO_HEAD = 150


class Pipeline(HeightPipeline):
    @staticmethod
    def head_settings():
        return HeadSettings()


def test_a_stuck_colour_head_delays_no_reject_and_loses_no_part(tmp_path):
    parts = [(200, 260, 9.0), (400, 470, 9.0), (600, 640, 6.0), (820, 900, 9.5)]   # gate in, gate out, height
    height_at = lambda c: max([h for a, b, h in parts if a + GATE_TO_LASER <= c <= b + GATE_TO_LASER] + [0.0])
    cfg = StationConfig.from_dict({
        "station": "core1", "zenoh": {"token": "0123456789abcdef"},
        "mcu": {"gate_to_laser": GATE_TO_LASER, "reject_offset": REJECT_OFFSET, "trigger_interval": 4},
        "processing": {"queue_frames": 10_000},
        "colour": {"gate_to_head": GATE_TO_LASER + LASER_TO_HEAD, "wait_s": 0.3, "max_wait_s": 30.0}})
    held = threading.Event()
    started = []

    def reconstruct(image, count):
        started.append(count)
        held.wait(30)                          # the colour head is stuck until the test lets it go
        return ColourShot(count, {"class": "tall", "decision": "fail", "max_height_mm": 9.0, "mean_height_mm": 9.0,
                                  "top_range_mm": 0.0, "slope_deg": 0.0, "volume_mm3": 1.0, "footprint_mm2": 1.0})

    source = RenderedSource(lambda pos, _: np.full((6, 6), pos, np.float32), queue_size=10_000)
    shots = RenderedSource(lambda pos, _: np.zeros((4, 4, 3), np.uint8), queue_size=10_000)
    store = PartStore(tmp_path / "s.sqlite", "core1")
    mcu = ScriptedMcu()
    colour = ColourHead(shots, reconstruct, queue_shots=1)
    daemon = EdgeDaemon(cfg, source, Pipeline(), store, mcu=mcu, colour=colour).start()
    n = k = 0
    try:
        for c in range(0, 1400):
            daemon.belt.note(c * 1e-3, c)
            for a, b, _ in parts:
                if c == a:
                    daemon.on_gate(True, c)
                if c == b:
                    daemon.on_gate(False, c)
                if c == (a + b) // 2 + GATE_TO_LASER + LASER_TO_HEAD:    # the MCU fires the colour head
                    k += 1
                    daemon.on_capture(k, c)
                    shots.trigger(k, 0.0, [])
            if c % 4 == 0:
                source.trigger(n, height_at(c), [])
                daemon.on_trigger(n, c)
                n += 1
            if c % 8 == 0:
                threading.Event().wait(0.002)
        assert daemon.drain()
        # every part is out (colour missing: its shot stuck or dropped) while the colour head is still stuck
        assert wait_for(lambda: len(store.since(0)) == 4, timeout=20)
        assert not held.is_set() and started == [(200 + 260) // 2 + GATE_TO_LASER + LASER_TO_HEAD]
        want = [((a + b) // 2 + GATE_TO_LASER + REJECT_OFFSET) for a, b, h in parts if h > 8]
        assert [r for r, _ in mcu.rejects] == want and all(now < at for at, now in mcu.rejects)
        recs = [p.record for p in store.since(0)]
        assert [r["missing_head"] for r in recs] == ["colour"] * 4
        assert all("within 0.3 s" in r["missing_reason"] or "gone past" in r["missing_reason"] for r in recs)
        counters = daemon.status()["counters"]
        assert counters["colour_dropped"] == 2          # one shot processing, one waiting: the other two dropped
        assert counters["colour_missing"] == 4 and counters["colour_hit_rate"] == 0.0
        held.set()                                      # the stuck shots come out now: late, not new parts
        assert wait_for(lambda: daemon.status()["counters"]["colour_late"] == 2, timeout=20)
        assert len(store.since(0)) == 4
    finally:
        held.set()
        daemon.stop()
        store.close()


def test_with_class_head_colour_the_colour_verdict_schedules_the_reject(tmp_path):
    """The recipe's class_head = "colour": the laser's pass does not decide; the shot's fail rejects the part, at
    its centre plus the offset, scheduled once the shot is in (the head is between the laser and the diverter)."""
    a, b = 200, 260
    centre = (a + b) // 2 + GATE_TO_LASER
    cfg = StationConfig.from_dict({
        "station": "core1", "zenoh": {"token": "0123456789abcdef"},
        "mcu": {"gate_to_laser": GATE_TO_LASER, "reject_offset": REJECT_OFFSET, "trigger_interval": 4},
        "processing": {"queue_frames": 10_000},
        "colour": {"gate_to_head": GATE_TO_LASER + LASER_TO_HEAD, "wait_s": 5.0}})

    class ColourNames(Pipeline):
        @staticmethod
        def head_settings():
            return HeadSettings(class_head="colour")

    def reconstruct(image, count):
        return ColourShot(count, {"class": "odd", "decision": "fail", "max_height_mm": 6.2, "mean_height_mm": 6.0,
                                  "top_range_mm": 0.1, "slope_deg": 0.0, "volume_mm3": 10.0, "footprint_mm2": 2.0,
                                  "failed_limits": [{"limit": "max_height_mm", "value": 6.2, "min": None, "max": 6.1}]})

    source = RenderedSource(lambda pos, _: np.full((6, 6), pos, np.float32), queue_size=10_000)
    shots = RenderedSource(lambda pos, _: np.zeros((4, 4, 3), np.uint8), queue_size=10_000)
    store = PartStore(tmp_path / "s.sqlite", "core1")
    mcu = ScriptedMcu()
    colour = ColourHead(shots, reconstruct)
    daemon = EdgeDaemon(cfg, source, ColourNames(), store, mcu=mcu, colour=colour).start()
    n = 0
    try:
        for c in range(0, 900):
            daemon.belt.note(c * 1e-3, c)
            if c == a:
                daemon.on_gate(True, c)
            if c == b:
                daemon.on_gate(False, c)
            if c == centre + LASER_TO_HEAD:
                daemon.on_capture(1, c)
                shots.trigger(1, 0.0, [])
                # the belt moves on only once the station has the shot's verdict (a lock-stepped belt)
                assert wait_for(lambda: len(store.since(0)) == 1, timeout=20)
            if c % 4 == 0:
                source.trigger(n, 6.0 if a + GATE_TO_LASER <= c <= b + GATE_TO_LASER else 0.0, [])
                daemon.on_trigger(n, c)
                n += 1
                if c < centre + LASER_TO_HEAD:
                    assert wait_for(lambda: daemon.counters.frames_processed == n, timeout=20)
        (record,) = [p.record for p in store.since(0)]
        assert (record["class"], record["decision"], record["class_head"]) == ("odd", "fail", "colour")
        assert record["heads"]["laser"]["decision"] == "pass" and record["max_height_mm"] == 6.2
        assert record["failed_limits"][0]["limit"] == "max_height_mm"
        assert mcu.rejects == [(centre + REJECT_OFFSET, centre + LASER_TO_HEAD)] and record["reject_at"] == centre + REJECT_OFFSET
    finally:
        daemon.stop()
        store.close()


def test_a_part_only_the_colour_head_saw_is_published_with_the_laser_named_missing(tmp_path):
    cfg = StationConfig.from_dict({
        "station": "core1", "zenoh": {"token": "0123456789abcdef"},
        "mcu": {"gate_to_laser": GATE_TO_LASER, "reject_offset": REJECT_OFFSET, "trigger_interval": 4},
        "processing": {"queue_frames": 10_000, "max_part_mm": 200.0},
        "colour": {"gate_to_head": GATE_TO_LASER + LASER_TO_HEAD}})
    fire = 600

    def reconstruct(image, count):
        return ColourShot(count, {"class": "flat", "decision": "pass", "max_height_mm": 4.0, "mean_height_mm": 3.9,
                                  "top_range_mm": 0.2, "slope_deg": 0.5, "volume_mm3": 400.0, "footprint_mm2": 100.0,
                                  "centroid_mm": [1.0, 450.0]},
                          heightmap=np.full((3, 4), 4.0, np.float32),
                          hm_meta={"pitch_mm": [0.5, 0.5], "origin_mm": [0.0, 449.0]})

    source = RenderedSource(lambda pos, _: np.zeros((6, 6), np.float32), queue_size=10_000)
    shots = RenderedSource(lambda pos, _: np.zeros((4, 4, 3), np.uint8), queue_size=10_000)
    store = PartStore(tmp_path / "s.sqlite", "core1")
    daemon = EdgeDaemon(cfg, source, Pipeline(), store, mcu=ScriptedMcu(), colour=ColourHead(shots, reconstruct)).start()
    n = 0
    try:
        for c in range(0, 1200):
            daemon.belt.note(c * 1e-3, c)
            if c == fire:                     # the gate's part the laser saw nothing of (below its threshold)
                daemon.on_capture(1, c)
                shots.trigger(1, 0.0, [])
                assert wait_for(lambda: daemon.colour.shots == 1, timeout=20)
            if c % 4 == 0:
                source.trigger(n, 0.0, [])
                daemon.on_trigger(n, c)
                n += 1
            if c % 8 == 0:
                threading.Event().wait(0.002)
        assert wait_for(lambda: len(store.since(0)) == 1, timeout=20)
        (part,) = store.since(0, with_heightmap=True)
        r = part.record
        assert (r["missing_head"], r["class"], r["centre_count"]) == ("laser", "flat", fire - LASER_TO_HEAD)
        assert r["missing_reason"].startswith("the laser head saw no part") and list(r["heads"]) == ["colour"]
        assert part.heightmap.shape == (3, 4) and part.hm_meta["origin_mm"] == [0.0, 449.0]
        assert daemon.status()["counters"]["colour_only"] == 1
    finally:
        daemon.stop()
        store.close()

"""A whole run of the simulated station: the real firmware in s51 under the plant, the live renderer, the edge
daemon over the pty link, results on Zenoh. Checked against the plant's truth: every part that crossed gate A
is published exactly once with its right class and decision, and each failing part's reject pulse fired when
that part's centre was at the diverter."""

import json
import shutil
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import wait_for  # noqa: E402

from stripeline.sim.demo import DemoGeometry, DemoRun, DemoScene  # noqa: E402
from stripeline.proto.session import close_session, open_session  # noqa: E402

pytestmark = [pytest.mark.hil,
              pytest.mark.skipif(shutil.which("s51") is None, reason="s51 not installed (make setup installs sdcc-ucsim)")]

FLAT = {"kind": "cylinder", "x_mm": -4.0, "radius_mm": 17.0, "height_mm": 20.0, "slope_deg": 0.0, "slope_dir_deg": 0.0}
LOW = {"kind": "cylinder", "x_mm": 5.0, "radius_mm": 18.0, "height_mm": 22.0, "slope_deg": 12.0, "slope_dir_deg": 40.0}
STEEP = {"kind": "cylinder", "x_mm": 0.0, "radius_mm": 18.0, "height_mm": 24.0, "slope_deg": 31.0, "slope_dir_deg": 200.0}
THIN = {"kind": "cylinder", "x_mm": 3.0, "radius_mm": 17.0, "height_mm": 2.4, "slope_deg": 0.0, "slope_dir_deg": 0.0}


def test_whole_run_over_the_emulated_mcu(tmp_path):
    specs = [STEEP, FLAT, THIN, LOW, FLAT, STEEP]
    scene = DemoScene(specs=specs, seed=4, geometry=DemoGeometry(speed_mm_s=40.0))
    port = 17460
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    got = []
    sub = host.declare_subscriber("stripeline/demo1/part", lambda s: got.append(json.loads(s.payload.to_string())))
    try:
        with DemoRun(scene, tmp_path, realtime=True, listen=[f"tcp/127.0.0.1:{port}"],
                     wait_for_camera=True) as demo:
            last = len(specs) - 1
            # until the last part's centre is past the diverter (its reject, if any, has fired)
            done = lambda: scene.part_centre_at(last, demo.mcu.snapshot()["belt_mm"]) > scene.geometry.diverter_mm + 5
            assert wait_for(done, timeout=150, step=0.2), f"belt stuck: {demo.mcu.snapshot()} {list(demo.station.daemon.faults)}"
            assert wait_for(lambda: len(got) >= len(specs), timeout=10)
            demo.station.daemon.controls.stop({})     # belt off: no more triggers, so the books can be closed
            assert demo.station.daemon.drain(10)
            time.sleep(0.5)   # anything published twice would arrive now
            plant = demo.mcu.plant
            counters = demo.station.daemon.counters
            faults = list(demo.station.daemon.faults)
        crossed = sorted({e.part for e in plant.gate_edges if e.gate == "A" and e.blocked})
        assert crossed == list(range(len(specs)))
        # every part once, in order, with the right class; the thin one fails on its height
        assert [p["seq"] for p in got] == list(range(1, len(specs) + 1)), faults
        assert [p["class"] for p in got] == [t["class"] for t in scene.truth]
        assert [p["decision"] for p in got] == ["pass", "pass", "fail", "pass", "pass", "pass"]
        # the gates and the laser agree on where each part is (gate window centre vs measured centroid)
        for p in got:
            assert abs((p["encoder_start"] + p["encoder_end"]) / 2 - p["centre_count"]) <= 4, p
        # the thin part's reject: one pulse, fired with that part's centre at the diverter (+-1 mm)
        assert len(plant.rejects) == 1
        pulse = plant.rejects[0]
        centre = scene.part_centre_at(2, pulse.belt_mm)
        assert abs(centre - scene.geometry.diverter_mm) < 1.0, (centre, pulse)
        assert abs(pulse.count - got[2]["reject_at"]) <= 1
        assert counters.rejects_late == 0 and counters.dropped_capture == 0
        # frames are accounted for: processed, or counted as dropped (visible), never silently lost
        assert counters.frames_captured == counters.frames_processed + counters.dropped_capture + counters.dropped_processing
    finally:
        sub.undeclare()
        close_session(host)


def test_a_live_session_recorded_replays_to_the_same_parts(tmp_path):
    """`record`: the live session (emulated MCU, renderer camera) saved as a scan recording; replaying it
    through the same pipeline, with no MCU, finds the same parts with the same classes."""
    from stripeline.edge.daemon.config import StationConfig
    from stripeline.edge.daemon.station import Station
    from stripeline.edge.recording import Recording

    specs = [LOW, FLAT, STEEP]
    scene = DemoScene(specs=specs, seed=6, geometry=DemoGeometry(speed_mm_s=40.0))
    rec_dir = tmp_path / "rec"
    (tmp_path / "live").mkdir()
    with DemoRun(scene, tmp_path / "live", realtime=True, listen=["tcp/127.0.0.1:17462"], record_to=rec_dir,
                 wait_for_camera=True) as demo:
        done = lambda: scene.part_centre_at(len(specs) - 1, demo.mcu.snapshot()["belt_mm"]) > scene.geometry.laser_mm + 40
        assert wait_for(done, timeout=120, step=0.2)
        demo.station.daemon.controls.stop({})
        assert demo.station.daemon.drain(10)
        live = [r.record for r in demo.station.daemon.results]
        frames = demo.station.daemon.counters.frames_processed
    rec = Recording(rec_dir)
    assert len(rec) == frames
    counts = [r.encoder for r in rec.records]
    assert counts == sorted(counts) and counts[-1] - counts[0] > 100
    config = StationConfig.from_dict({
        "station": "again", "calibration": str(rec.calibration_path), "store": str(tmp_path / "again.sqlite"),
        "camera": {"source": "recording", "path": str(rec_dir), "pace": "fast"},
        "zenoh": {"listen": ["tcp/127.0.0.1:17463"], "token": "0123456789abcdef"}})
    with Station(config) as again:
        assert again.daemon.finished.wait(60)
        replayed = [r.record for r in again.daemon.results]
    assert [p["class"] for p in live] == [t["class"] for t in scene.truth]
    assert [p["class"] for p in replayed] == [p["class"] for p in live]
    for a, b in zip(live, replayed):
        assert abs(a["max_height_mm"] - b["max_height_mm"]) < 0.05
        assert abs(a["centre_count"] - b["centre_count"]) <= 2


def test_a_hung_daemon_stops_the_belt_and_it_restarts_when_it_recovers(tmp_path):
    """The heartbeat to the MCU follows the processing thread: if processing hangs, the firmware's 400 ms
    failsafe stops the belt (nothing passes uninspected); when processing turns again, the belt restarts."""
    import threading as th

    scene = DemoScene(specs=[FLAT, LOW], seed=7, geometry=DemoGeometry(speed_mm_s=40.0))
    with DemoRun(scene, tmp_path, realtime=True, listen=["tcp/127.0.0.1:17466"], wait_for_camera=True) as demo:
        daemon = demo.station.daemon
        assert wait_for(lambda: daemon.counters.frames_processed > 20 and demo.mcu.snapshot()["motor_on"], 60)
        release = th.Event()
        pipeline = demo.station.pipeline
        original = pipeline.add_frame
        pipeline.add_frame = lambda image, encoder: (release.wait(20), original(image, encoder))[1]
        assert wait_for(lambda: not demo.mcu.snapshot()["motor_on"], 20), "the belt kept running under a hung daemon"
        assert wait_for(lambda: demo.mcu.snapshot()["speed_mm_s"] < 1.0, 10)
        assert any("heartbeat" in f for f in daemon.faults)
        release.set()
        pipeline.add_frame = original
        assert wait_for(lambda: demo.mcu.snapshot()["motor_on"] and demo.mcu.snapshot()["speed_mm_s"] > 10, 30)
        assert demo.station.mcu.recoveries >= 1

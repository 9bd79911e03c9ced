"""The whole station with both heads over the emulated MCU (the real firmware in s51 fires the colour head at each
part's CAPTURE count): every part measured by both heads with both results in its Zenoh message, a part shot
with the colour head's lens covered published with the colour head named as missing, and the session's
recording replayed through the same pipeline giving the colour head the same results. Ground truth: the plant
(where each part really was at each pulse) and the renderers' part specs."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import TOKEN, wait_for  # noqa: E402

from stripeline.edge.daemon.config import StationConfig  # noqa: E402
from stripeline.edge.daemon.station import Station  # noqa: E402
from stripeline.proto import payloads  # noqa: E402
from stripeline.proto.session import close_session, open_session  # noqa: E402
from stripeline.sim.demo import DemoRun, DemoScene  # noqa: E402

pytestmark = pytest.mark.hil

SPECS = [
    {"kind": "cylinder", "x_mm": -4.0, "radius_mm": 17.0, "height_mm": 20.0, "slope_deg": 0.0, "slope_dir_deg": 0.0},
    {"kind": "cylinder", "x_mm": 3.0, "radius_mm": 17.5, "height_mm": 22.0, "slope_deg": 12.0, "slope_dir_deg": 60.0},
    {"kind": "cylinder", "x_mm": 0.0, "radius_mm": 17.0, "height_mm": 21.0, "slope_deg": 0.0, "slope_dir_deg": 0.0},
    {"kind": "cylinder", "x_mm": 5.0, "radius_mm": 18.0, "height_mm": 24.0, "slope_deg": 30.0, "slope_dir_deg": 200.0},
]
COVERED = 2          # this part's shot is taken with the colour head's lens covered


def subscribe(host, station, into):
    return host.declare_subscriber(f"stripeline/{station}/part", lambda s: into.append(s.payload.to_bytes()))


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    work = tmp_path_factory.mktemp("colour-station")
    scene = DemoScene(specs=SPECS, colour=True)
    scene.covered_parts = {COVERED}
    port = 17551
    parts = []
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    sub = subscribe(host, "demo1", parts)
    try:
        with DemoRun(scene, work, realtime=False, listen=[f"tcp/127.0.0.1:{port}"], record_to=work / "rec") as demo:
            done = wait_for(lambda: len(parts) >= len(SPECS), timeout=400, step=0.2)
            status = demo.station.daemon.status()
            captures = list(demo.mcu.plant.captures)
            assert done, f"{len(parts)} of {len(SPECS)} parts published; counters {status['counters']}"
    finally:
        sub.undeclare()
        close_session(host)
    got = sorted((payloads.parse_part(p, "demo1") for p in parts), key=lambda p: p["seq"])
    return scene, got, status, captures, work


def test_every_part_is_measured_by_both_heads_in_its_message(live):
    scene, got, status, captures, _ = live
    assert len(got) == len(SPECS)
    for i, (part, truth) in enumerate(zip(got, scene.truth)):
        assert part["class"] == truth["class"] and part["class_head"] == "laser"
        assert part["heads"]["laser"]["max_height_mm"] == pytest.approx(truth["max_height_mm"], abs=0.6)
        if i == COVERED:
            continue
        colour = part["heads"]["colour"]
        assert "missing_head" not in part, part.get("missing_reason")
        assert colour["class"] == truth["class"]
        assert colour["max_height_mm"] == pytest.approx(truth["max_height_mm"], abs=2.5)
        assert part["agreement"]["max_height_mm"] == pytest.approx(
            colour["max_height_mm"] - part["heads"]["laser"]["max_height_mm"], abs=1e-3)
        assert isinstance(part["disagree"], bool)
    c = status["counters"]
    assert c["colour_parts"] == len(SPECS) - 1 and c["colour_missing"] == 1 and c["colour_dropped"] == 0
    assert c["colour_only"] == 0 and c["colour_late"] == 0 and c["colour_captures"] == len(captures)


def test_each_colour_result_is_the_shot_the_mcu_fired_at_that_part(live):
    scene, got, _, captures, _ = live
    # the plant's truth: which part was under the head at each pulse, at which count
    by_part = {rec.part: rec for rec in captures if rec.part is not None}
    assert sorted(by_part) == list(range(len(SPECS)))
    mm_per_count = 1.0 / scene.counts_per_mm
    for i, part in enumerate(got):
        rec = by_part[i]
        assert abs(rec.offset_mm) <= 2 * mm_per_count + 0.5     # fired with the part's centre at the head
        if i != COVERED:
            assert part["heads"]["colour"]["capture_count"] == rec.count


def test_a_covered_colour_head_is_published_with_the_missing_head_named(live):
    _, got, _, _, _ = live
    covered = got[COVERED]
    assert covered["missing_head"] == "colour" and list(covered["heads"]) == ["laser"]
    assert "covered" in covered["missing_reason"]
    assert "agreement" not in covered and covered["decision"] in ("pass", "fail")


def test_the_recorded_session_replays_both_heads_through_the_same_pipeline(live, tmp_path):
    scene, got, _, _, work = live
    rec = work / "rec"
    assert (rec / "colour.csv").is_file()
    port = 17552
    text = f"""
station = "again1"
calibration = "{rec / 'calibration.json'}"
store = "{tmp_path / 'parts.sqlite'}"
[camera]
source = "recording"
path = "{rec}"
pace = "fast"
[colour]
gate_to_head = {scene.scenario.colour_head_counts - scene.gate_to_laser}
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
token = "{TOKEN}"
"""
    (tmp_path / "station.toml").write_text(text)
    (tmp_path / "station.toml").chmod(0o600)
    parts = []
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    sub = subscribe(host, "again1", parts)
    try:
        with Station(StationConfig.load(tmp_path / "station.toml")) as station:
            assert station.daemon.finished.wait(300)
            assert wait_for(lambda: len(parts) >= len(SPECS) and station.store.pending_count() == 0, 30)
    finally:
        sub.undeclare()
        close_session(host)
    again = sorted((payloads.parse_part(p, "again1") for p in parts), key=lambda p: p["seq"])
    assert [p.get("missing_head") for p in again] == [p.get("missing_head") for p in got]
    for live_part, replayed in zip(got, again):
        assert replayed["class"] == live_part["class"]
        if "colour" in live_part["heads"]:
            # the same shots at the same counts through the same code: the same colour results
            a, b = live_part["heads"]["colour"], replayed["heads"]["colour"]
            assert {k: v for k, v in a.items() if k != "process_ms"} == {k: v for k, v in b.items() if k != "process_ms"}

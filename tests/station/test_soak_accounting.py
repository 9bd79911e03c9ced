"""Issue 12 soak: no part dropped. The soak's oracle names what became of every part the plant passed; the
pipeline measures a part past the encoder's u32 wrap; a window the inspection finds no part in is published
as a part saying why (not dropped); a gate/laser disagreement is published flagged for review."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_station_daemon_core import ScriptedMcu  # noqa: E402

from stripeline.edge.calibration import Calibration  # noqa: E402
from stripeline.edge.camera.base import CameraSource, Frame  # noqa: E402
from stripeline.edge.daemon.config import StationConfig  # noqa: E402
from stripeline.edge.daemon.core import EdgeDaemon  # noqa: E402
from stripeline.edge.daemon.pipeline import LaserPipeline  # noqa: E402
from stripeline.edge.recording import Recording  # noqa: E402
from stripeline.edge.store import PartStore  # noqa: E402
from stripeline.proto.payloads import PART  # noqa: E402
from stripeline.sim.laser_parts import PartSpec  # noqa: E402
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, write_scan  # noqa: E402
from stripeline.sim.soak import account  # noqa: E402

WRAP = 2 ** 32


def test_account_names_what_became_of_every_part():
    mpc = 0.2
    centres = [100.0, 200.0, 300.0, 400.0, 500.0]      # belt travel at which each part's centre is at the laser
    lengths = [30.0] * 5
    # life 0: belt_mm = count * mpc + 10; life 1 (a new daemon, counts from 0 again): belt_mm = count * mpc + 350
    count_map = [(0, c, c * mpc + 10.0) for c in range(0, 1500, 100)] + \
                [(1, c, c * mpc + 350.0) for c in range(0, 1000, 100)]
    records = [(0, (100 - 10) / mpc, "a", None),          # part 0 measured
               (0, (203 - 10) / mpc, "b", None),          # part 1 measured, 3 mm off
               (0, (205 - 10) / mpc, "b2", None),         # ... and again: a duplicate
               (0, (250 - 10) / mpc, "x", None),          # between parts: on no part
               (1, (400 - 350) / mpc, "c", "not measured: MCU down")]   # part 3, published unmeasured
    belt_times = [(t, 10.0 * t) for t in range(60)]        # 10 mm/s
    injected = [{"what": "mcu_silent", "at_s": 29.0, "for_s": 2.5}]
    acc = account(centres, lengths, [0, 1, 2, 3], records, count_map, mpc, belt_times, injected)
    assert acc["measured"] == 2
    assert acc["not_measured"] == [{"part": 3, "at_s": 40, "reason": "not measured: MCU down"}]
    # part 2 (at the laser at 30 s, while the MCU was down) has no record at all: lost, with the injection named
    assert acc["lost"] == [{"part": 2, "at_s": 30, "during": ["mcu_silent"]}]
    assert acc["duplicates"] == [{"part": 1, "records": 2}]
    assert [p["uid"] for p in acc["phantoms"]] == ["x"]
    # part 4 has not passed: neither measured nor lost
    assert all(x["part"] != 4 for x in acc["lost"] + acc["not_measured"])


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("wrap")
    parts, y = [], 30.0
    for i in range(3):
        parts.append(PartSpec("cylinder", x_mm=0.0, y_mm=y + 18, radius_mm=16.0, height_mm=20.0,
                              slope_deg=[0.0, 12.0, 30.0][i], slope_dir_deg=40.0 * i))
        y += 36 + 25
    truth = write_scan(out, paper_calibration(image_size=(376, 240), mm_per_px=0.42), parts,
                       BeltMotion(speed_mm_s=40, wobble=0.3))
    return out, truth


class ShiftedCamera(CameraSource):
    """A recording whose encoder counts are moved on by `offset` (a station past the encoder's u32 wrap)."""

    hardware_triggered = True
    warnings: list = []
    info = {"source": "shifted"}
    dropped = 0

    def __init__(self, recording: Recording, offset: int) -> None:
        self.recording, self.offset = recording, offset

    def frames(self, stop):
        for i, r in enumerate(self.recording.records):
            yield Frame(self.recording.load_frame(i), r.t_us, r.index, r.encoder + self.offset)


def _run(tmp_path, out, truth, offset, gates):
    mpc, c0 = truth["mm_per_count"], truth.get("start_count", 0)
    cfg = StationConfig.from_dict({"station": "wrap1", "zenoh": {"token": "0123456789abcdef"},
                                   "mcu": {"padding": 40}, "processing": {"queue_frames": 10_000}})
    store = PartStore(tmp_path / f"p{offset}.sqlite", "wrap1")
    mcu = ScriptedMcu()
    daemon = EdgeDaemon(cfg, ShiftedCamera(Recording(out), offset),
                        LaserPipeline(Calibration.load(out / "calibration.json")), store, mcu=mcu)
    for lo_mm, hi_mm in gates:                                 # the entry gate at the laser line
        daemon.on_gate(True, offset + int(c0 + lo_mm / mpc))
        daemon.on_gate(False, offset + int(c0 + hi_mm / mpc))
    daemon.start()
    try:
        assert daemon.finished.wait(120)
        status = daemon.status()
    finally:
        daemon.stop()
    recs = [p.record for p in store.since(0)]
    store.close()
    return recs, status, mcu


def test_parts_past_the_encoder_wrap_are_measured_as_before_it(tmp_path, scan):
    # the map's rows kept y (mm of belt travel) as float32: at 2^32 counts (8e8 mm) that steps by 64 mm, and
    # the cut of every part came back empty (the soak's first MCU life lost its parts)
    out, truth = scan
    mpc, c0 = truth["mm_per_count"], truth.get("start_count", 0)
    gates = [(p["centroid_mm"][1] - 20, p["centroid_mm"][1] + 20) for p in truth["parts"]]
    before, _, _ = _run(tmp_path, out, truth, 0, gates)
    after, _, _ = _run(tmp_path, out, truth, WRAP + 123, gates)
    assert len(before) == len(after) == 3
    assert all(r.get("not_measured") is None for r in before + after)
    for b, a, true in zip(before, after, truth["parts"]):
        assert a["class"] == b["class"]
        assert abs(a["max_height_mm"] - b["max_height_mm"]) < 0.3     # (the map grid at other y: within its steps)
        assert abs((a["centre_count"] - WRAP - 123 - c0) * mpc - true["centroid_mm"][1]) < 2.0


def test_a_window_with_no_part_in_it_is_published_as_not_measured(tmp_path, scan):
    out, truth = scan
    ys = [p["centroid_mm"][1] for p in truth["parts"]]
    empty = (ys[0] + 28.0, ys[0] + 33.0)        # the entry gate blocked over bare belt between parts 0 and 1
    gates = [(y - 20, y + 20) for y in ys]
    gates.insert(1, empty)
    recs, status, mcu = _run(tmp_path, out, truth, 0, gates)
    measured = [r for r in recs if r.get("not_measured") is None]
    unmeasured = [r for r in recs if r.get("not_measured") is not None]
    assert len(measured) == 3 and len(unmeasured) == 1
    r = unmeasured[0]
    # a part, with why, diverted (not inspected is not passed), and a valid part message
    assert r["class"] == "unmeasured" and r["decision"] == "fail" and r["not_measured"].startswith("not measured:")
    assert "gate/laser disagreement" in r["not_measured"] and "review" not in r
    mpc, c0 = truth["mm_per_count"], truth.get("start_count", 0)
    assert abs((r["centre_count"] - c0) * mpc - sum(empty) / 2) < 15.0
    assert r["reject_at"] in [c for c, _ in mcu.rejects]
    PART.check(r)
    assert status["counters"]["parts_not_measured"] == 1 and status["counters"]["empty_windows"] == 1
    assert np.isfinite([m["max_height_mm"] for m in measured]).all()

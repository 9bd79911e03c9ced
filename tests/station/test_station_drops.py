"""Dropped frames (issue 12 item 10): frames lost before processing are counted and reported (status and a
fault), and a gap they leave in the map does not cut a part in two: 8 parts through the gate give exactly 8
results, each once, with its true class. The real laser pipeline on a rendered recording; the camera here
loses bursts of frames as one pushed faster than processing does."""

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
from stripeline.sim.laser_parts import PartSpec  # noqa: E402
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, write_scan  # noqa: E402

N_PARTS = 8


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("drops")
    rng = np.random.default_rng(3)
    parts, y = [], 30.0
    for i in range(N_PARTS):
        parts.append(PartSpec("cylinder", x_mm=float(rng.uniform(-8, 8)), y_mm=y + 18, radius_mm=18.0,
                              height_mm=22.0, slope_deg=[0.0, 12.0, 30.0][i % 3],
                              slope_dir_deg=float(rng.uniform(0, 360))))
        y += 36 + 25
    truth = write_scan(out, paper_calibration(image_size=(376, 240), mm_per_px=0.42), parts,
                       BeltMotion(speed_mm_s=40, wobble=0.3))
    return out, truth


class LossyCamera(CameraSource):
    """A recording replayed by a camera that loses `burst` frames out of every `every` (its queue overflowed)."""

    hardware_triggered = True
    warnings: list = []

    def __init__(self, recording: Recording, burst: int, every: int) -> None:
        self.recording = recording
        self.burst, self.every = burst, every
        self.info = {"source": "lossy"}
        self.dropped = 0

    def frames(self, stop):
        for i, r in enumerate(self.recording.records):
            if i % self.every < self.burst:
                self.dropped += 1
                continue
            yield Frame(self.recording.load_frame(i), r.t_us, r.index, r.encoder)


def test_dropped_frames_are_reported_and_split_no_part(tmp_path, scan):
    out, truth = scan
    recording = Recording(out)
    mpc, c0 = truth["mm_per_count"], truth.get("start_count", 0)
    cfg = StationConfig.from_dict({"station": "drops1", "zenoh": {"token": "0123456789abcdef"},
                                   "mcu": {"padding": 40}, "processing": {"queue_frames": 10_000}})
    store = PartStore(tmp_path / "p.sqlite", "drops1")
    camera = LossyCamera(recording, burst=6, every=30)        # 20 % of the frames, 6 in a row
    daemon = EdgeDaemon(cfg, camera, LaserPipeline(Calibration.load(out / "calibration.json")), store,
                        mcu=ScriptedMcu())
    for p in truth["parts"]:                                   # the entry gate at the laser line
        y = p["centroid_mm"][1]
        daemon.on_gate(True, int(c0 + (y - 20) / mpc))
        daemon.on_gate(False, int(c0 + (y + 20) / mpc))
    daemon.start()
    try:
        assert daemon.finished.wait(120)
        status = daemon.status()
    finally:
        daemon.stop()
    assert camera.dropped == sum(1 for i in range(len(recording)) if i % 30 < 6) > 0
    assert status["counters"]["dropped_capture"] == camera.dropped
    assert any("frames dropped" in f for f in status["faults"])
    recs = [p.record for p in store.since(0)]
    assert len(recs) == N_PARTS and [r["seq"] for r in recs] == list(range(1, N_PARTS + 1))
    # a gap of 3 mm may cost a measurement its precision (it is filled from the profiles either side), never a part
    right = sum(r["class"] == p["class"] for r, p in zip(recs, truth["parts"]))
    assert right >= N_PARTS - 1, [r["class"] for r in recs]
    for got, true in zip(recs, truth["parts"]):
        travelled = (got["centre_count"] - c0) * mpc
        assert abs(travelled - true["centroid_mm"][1]) < 2.0
    store.close()


class StoppedBelt(CameraSource):
    """A free-running camera over a belt that stops with a part half under the laser: the frames up to the
    part's middle, then the same view at the same count until the source ends (a recording's end)."""

    hardware_triggered = False
    warnings: list = []
    info = {"source": "stopped"}
    dropped = 0

    def __init__(self, recording: Recording, middle: int, lead: int) -> None:
        self.recording, self.middle, self.lead = recording, middle, lead

    def frames(self, stop):
        rec = self.recording
        for k, j in enumerate(range(self.middle - self.lead, self.middle)):
            yield Frame(rec.load_frame(j), rec.records[j].t_us, k, rec.records[j].encoder)
        still, r = rec.load_frame(self.middle), rec.records[self.middle]
        for k in range(200):
            yield Frame(still, r.t_us + 12_000 * k, self.lead + k, r.encoder)


def test_a_belt_stopped_under_a_part_yields_no_part(tmp_path, scan):
    out, truth = scan
    recording = Recording(out)
    mpc, c0 = truth["mm_per_count"], truth.get("start_count", 0)
    y = truth["parts"][0]["centroid_mm"][1]
    middle = min(range(len(recording)), key=lambda k: abs((recording.records[k].encoder - c0) * mpc - y))
    cfg = StationConfig.from_dict({"station": "stop1", "zenoh": {"token": "0123456789abcdef"},
                                   "processing": {"queue_frames": 10_000}})
    store = PartStore(tmp_path / "p.sqlite", "stop1")
    daemon = EdgeDaemon(cfg, StoppedBelt(recording, middle, lead=30),
                        LaserPipeline(Calibration.load(out / "calibration.json")), store)
    daemon.start()
    try:
        assert daemon.finished.wait(60)
        status = daemon.status()
    finally:
        daemon.stop()
    # half a part is no measurement: nothing stored or published, but counted and said
    assert store.since(0) == [] and daemon.counters.parts == 0
    assert status["counters"]["parts_incomplete"] == 1
    assert any("not seen whole" in f for f in status["faults"])
    store.close()

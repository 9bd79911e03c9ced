"""The two heads' results of a part joined (daemon.heads): pairing in belt order, agreement, the class head, the
bounds on waiting; the colour head's worker (daemon.colour_head): pairing by CAPTURE, bounded queue, drops counted."""

import threading
import time

import numpy as np
import pytest

from stripeline.edge.camera.base import CameraSource, Frame
from stripeline.edge.daemon.colour_head import ColourHead, ColourShot, decimate
from stripeline.edge.daemon.heads import HeadJoiner, join_record
from stripeline.edge.parts.recipe import HeadSettings, Recipe
from stripeline.edge.errors import RecipeError
from stripeline.proto.payloads import PART

from station_util import wait_for


def laser(centre, **over):
    r = {"class": "flat", "decision": "pass", "max_height_mm": 20.0, "mean_height_mm": 19.5, "top_range_mm": 0.5,
         "slope_deg": 1.0, "volume_mm3": 20000.0, "footprint_mm2": 1000.0, "centre_count": centre,
         "centroid_mm": [0.0, centre * 0.2], "failed_limits": []}
    r.update(over)
    return r


def shot(count, **over):
    m = None if over.pop("empty", False) else laser(0, **over)
    if m is not None:
        m.pop("centre_count")
    return ColourShot(count, m, None if m is not None else "colour head: lens covered", points=900)


def record(joined):
    """The record as the store would publish it: checked against the part schema."""
    r = {**joined.record, "id": "st-0123456789ab", "station": "st", "seq": 1, "t": 1.7e9}
    return PART.check(r)


class Progress:
    def __init__(self):
        self.belt = self.laser = self.colour = None
        self.done = False

    def __call__(self):
        return self.belt, self.laser, self.colour, self.done


def joiner(settings=HeadSettings(), offset=100, **kw):
    p = Progress()
    j = HeadJoiner(lambda: settings, offset, match_counts=10, settle_counts=50, progress=p, **kw)
    return j, p


def test_parts_and_shots_pair_in_belt_order_and_the_odd_ones_out_are_named():
    j, p = joiner()
    for c in (1000, 1200, 1400, 1600):
        j.add_laser(laser(c))
    # the head fires 100 counts after the laser line: shots for 1000 (+3 counts), 1400 (the one for 1200 lost),
    # 1455 (a part the laser never saw), 1600; then a shot of nothing the laser saw nothing at either
    j.add_shots([shot(1103), shot(1502), shot(1555), shot(1704, max_height_mm=20.9), shot(1900, empty=True)])
    p.laser = 2000
    out = j.ready()
    assert [(o.record.get("missing_head"), o.record["centre_count"]) for o in out] == [
        (None, 1000), ("colour", 1200), (None, 1400), ("laser", 1455), (None, 1600)]
    first, lost, seen, only, far = (record(o) for o in out)
    assert first["heads"]["colour"]["capture_count"] == 1103 and first["disagree"] is False
    assert "1300" in lost["missing_reason"] and "lost" in lost["missing_reason"]
    assert only["missing_reason"].startswith("the laser head saw no part") and "laser" not in only["heads"]
    assert far["agreement"]["max_height_mm"] == pytest.approx(0.9) and far["disagree"] is True
    assert j.tallies()["colour_empty_shots"] == 1 and j.tallies()["colour_parts"] == 3
    assert j.tallies()["colour_hit_rate"] == pytest.approx(3 / 4)


def test_a_covered_colour_head_is_named_as_the_missing_head_with_its_reason():
    j, p = joiner()
    j.add_laser(laser(500))
    j.add_shots([shot(600, empty=True)])
    (out,) = j.ready()
    r = record(out)
    assert r["missing_head"] == "colour" and r["missing_reason"] == "colour head: lens covered"
    assert list(r["heads"]) == ["laser"] and "agreement" not in r and "disagree" not in r


def test_a_part_waits_for_its_shot_only_within_the_bounds():
    j, p = joiner(wait_s=0.5, max_wait_s=3.0)
    j.add_laser(laser(500))
    t = time.monotonic()
    assert j.ready(t) == []                         # the belt has not reached the colour head for it yet
    p.belt = 600                                    # at the head: the shot may still be processing
    assert j.ready(t + 0.1) == []
    p.belt = 611
    assert j.ready(t + 0.2) == []                   # passed: the processing bound starts now
    (out,) = j.ready(t + 0.75)
    assert out.record["missing_head"] == "colour" and "within 0.5 s" in out.record["missing_reason"]
    # its shot, coming after all, is not published as a part of its own: counted late
    j.add_shots([shot(604)])
    assert j.ready(t + 0.8) == [] and j.tallies()["colour_late"] == 1 and not j.shots
    # a belt that stops before the head: the hard bound
    j.add_laser(laser(5000))
    t = time.monotonic()
    assert j.ready(t + 2.9) == []
    (out,) = j.ready(t + 3.1)
    assert "belt stopped" in out.record["missing_reason"]
    # the end of a session decides every part at once
    j.add_laser(laser(9000))
    (out,) = j.ready(final=True)
    assert "session ended" in out.record["missing_reason"]


def test_a_part_the_laser_could_not_measure_takes_the_colour_heads_measurements():
    j, p = joiner()
    unmeasured = {"class": "unmeasured", "decision": "fail", "not_measured": "not measured: no part found",
                  "encoder_start": 480, "encoder_end": 520, "centre_count": 500}
    j.add_laser(unmeasured)
    j.add_laser(dict(unmeasured, centre_count=900))
    j.add_shots([shot(601)])
    p.colour = 1100                      # the colour head is past the second: its shot was lost
    seen, alone = j.ready()
    r = record(seen)
    assert (r["class"], r["decision"], r["missing_head"]) == ("unmeasured", "fail", "laser")
    assert r["missing_reason"] == "not measured: no part found" and r["heads"]["colour"]["capture_count"] == 601
    assert "heads" not in record(alone) and record(alone)["class"] == "unmeasured"
    assert j.tallies()["colour_parts"] == 0 and j.tallies()["colour_missing"] == 0


def test_a_shot_no_laser_part_claims_waits_until_the_laser_is_past_it():
    j, p = joiner()
    j.add_shots([shot(1100)])
    p.laser = 1000 + 49
    assert j.ready() == []
    p.laser = 1000 + 50
    (out,) = j.ready()
    assert out.record["missing_head"] == "laser" and out.laser is None


@pytest.mark.parametrize("class_head, colour_over, want_class, want_decision, disagree", [
    ("laser", {"class": "low-slope", "top_range_mm": 0.9}, "flat", "pass", False),
    ("colour", {"class": "low-slope", "decision": "fail", "top_range_mm": 0.9}, "low-slope", "fail", False),
    ("both", {}, "flat", "pass", False),
    ("both", {"class": "low-slope", "top_range_mm": 0.9}, "flat", "fail", True),
])
def test_the_recipe_says_which_head_names_the_class(class_head, colour_over, want_class, want_decision, disagree):
    r = join_record(laser(100), shot(200, **colour_over), HeadSettings(class_head=class_head))
    assert (r["class"], r["decision"], r["disagree"], r["class_head"]) == (want_class, want_decision, disagree, class_head)
    if class_head == "colour":
        assert r["top_range_mm"] == 0.9 and r["heads"]["laser"]["top_range_mm"] == 0.5


def test_agreement_is_colour_minus_laser_and_the_tolerances_come_from_the_recipe():
    r = join_record(laser(100), shot(200, max_height_mm=20.3, volume_mm3=20800.0), HeadSettings())
    assert r["agreement"] == {"max_height_mm": pytest.approx(0.3), "top_range_mm": 0.0, "volume_pct": pytest.approx(4.0)}
    assert r["disagree"] is False                         # within 0.5 mm and 5 %
    tight = HeadSettings(max_height_tol_mm=0.2)
    assert join_record(laser(100), shot(200, max_height_mm=20.3), tight)["disagree"] is True
    assert join_record(laser(100), shot(200, volume_mm3=21200.0), HeadSettings())["disagree"] is True


def test_recipe_heads_table_is_checked(tmp_path):
    assert Recipe.default().heads == HeadSettings()
    base = Recipe.default_path().read_text().split("[heads]")[0]
    # (the file's schema may refuse first, naming the key its own way: both name the key and what it must be)
    for table, says in (('class_head = "sonar"', r"class_head'? must be one of \W*laser\W+colour\W+both"),
                        ("volume_tol_pct = -1", "volume_tol_pct'? must be"),
                        ("max_height_tol_mm = nan", "max_height_tol_mm'? must be"),
                        ("tolerance = 1", "tolerance")):
        path = tmp_path / "r.toml"
        path.write_text(base + "[heads]\n" + table + "\n")
        with pytest.raises(RecipeError, match=says):
            Recipe.load(path)
    path.write_text(base + '[heads]\nclass_head = "both"\nvolume_tol_pct = 2\n')
    assert Recipe.load(path).heads == HeadSettings(class_head="both", volume_tol_pct=2.0)


# ---- the worker -------------------------------------------------------------------------------------------------

class Shots(CameraSource):
    """Colour frames on demand (the test's camera): `fire(index)` exposes frame `index`."""

    hardware_triggered = True

    def __init__(self):
        self.info, self.warnings = {"source": "test"}, []
        self.pending = []
        self.done = threading.Event()

    def fire(self, index, value=1):
        self.pending.append(Frame(np.full((4, 4, 3), value, np.uint8), time.monotonic_ns() // 1000, index))

    def frames(self, stop):
        while not stop.is_set():
            if self.pending:
                yield self.pending.pop(0)
            elif self.done.is_set():
                return
            else:
                time.sleep(0.002)


def test_the_worker_pairs_frames_with_capture_counts_and_drops_when_behind():
    gate = threading.Event()
    seen = []

    def reconstruct(image, count):
        gate.wait(5)
        seen.append(count)
        if image[0, 0, 0] == 0:
            return ColourShot(count, None, "covered")
        return ColourShot(count, {"max_height_mm": 1.0}, points=10, cloud=np.zeros((12000, 3), np.float32))

    src = Shots()
    head = ColourHead(src, reconstruct, queue_shots=1)
    stop = threading.Event()
    head.start(stop)
    try:
        for n, count in ((1, 100), (2, 300), (3, 500), (4, 700)):
            head.on_capture(n, count)
        src.fire(1)                    # being reconstructed (held at the gate)
        wait_for(lambda: head._frames.qsize() == 0 and head.frames == 1)
        src.fire(2)                    # waits in the queue
        src.fire(3, value=0)           # the queue is full: dropped
        assert wait_for(lambda: head.dropped == 1)
        gate.set()
        assert wait_for(lambda: head.shots == 2)
        src.fire(4, value=0)
        assert wait_for(lambda: head.shots == 3)
        shots = head.take()
        assert [s.capture_count for s in shots] == [100, 300, 700] and seen == [100, 300, 700]
        assert shots[0].cloud.shape == (4000, 3)          # decimated to at most 5000, evenly
        assert shots[2].measurements is None and shots[2].reason == "covered"
        assert head.tallies()["colour_dropped"] == 1 and head.tallies()["colour_measured"] == 2
        assert any("dropped" in f for f in head.take_faults())
        src.fire(9)                    # no CAPTURE for it: unpaired after the wait
        head.PAIRING_WAIT_S = 0.2
        assert wait_for(lambda: head.unpaired == 1, timeout=5)
    finally:
        stop.set()
        head.join()


def test_decimate_keeps_at_most_the_bound_evenly():
    cloud = np.arange(30_000, dtype=np.float32).repeat(3).reshape(-1, 3)
    out = decimate(cloud, 5000)
    assert len(out) == 5000 and out[0, 0] == 0 and out[-1, 0] == 29_994
    assert len(decimate(cloud[:10], 5000)) == 10


# ---- station.toml [colour] ------------------------------------------------------------------------------------

def test_the_colour_table_is_checked_and_defaults_follow_the_camera(tmp_path):
    from stripeline.edge.daemon.config import ConfigError, StationConfig

    token = {"token": "t" * 20}
    base = {"station": "s1", "zenoh": token}
    assert StationConfig.from_dict(base).colour is None                   # no colour head fitted
    c = StationConfig.from_dict({**base, "colour": {"gate_to_head": 900}}).colour
    assert c == {"gate_to_head": 900, "match_mm": 10.0, "wait_s": 2.0, "max_wait_s": 30.0, "queue_shots": 1,
                 "source": "renderer"}
    replay = StationConfig.from_dict({**base, "camera": {"source": "recording", "path": str(tmp_path), "pace": "fast"},
                                      "colour": {}}).colour
    assert (replay["source"], replay["path"], replay["pace"]) == ("recording", str(tmp_path), "fast")
    for table, says in (({"gate_to_head": 40_000}, "'colour.gate_to_head' must be a whole number 0..32767"),
                        ({"wait_s": float("nan")}, "'colour.wait_s' must be a finite number"),
                        ({"queue_shots": 0}, "'colour.queue_shots' must be a whole number 1..64"),
                        ({"source": "sonar"}, "'colour.source' must be one of device, recording, renderer"),
                        ({"match": 3}, "unknown key 'colour.match' \\(did you mean 'colour.match_mm'\\?\\)")):
        with pytest.raises(ConfigError, match=says):
            StationConfig.from_dict({**base, "colour": table})


def test_the_example_config_documents_the_colour_table():
    import tomllib
    from pathlib import Path

    from stripeline.edge.daemon.config import SCHEMA, _Checker

    lines = (Path(__file__).parents[2] / "examples" / "station.toml").read_text().splitlines()
    block = "\n".join(l[2:] for l in lines[lines.index("# [colour]"):lines.index("[zenoh]")] if l.startswith("# "))
    table = tomllib.loads(block)
    _Checker("examples/station.toml [colour]", block).keys(table, "", SCHEMA)
    assert {"source", "gate_to_head", "wait_s", "max_wait_s", "queue_shots", "match_mm"} <= set(table["colour"])


def test_a_colour_camera_that_fails_is_a_fault_and_ends_the_wait():
    from stripeline.edge.camera.base import CameraError

    class Broken(Shots):
        def frames(self, stop):
            raise CameraError("colour camera 1 stopped delivering frames")
            yield

    head = ColourHead(Broken(), lambda image, count: None)
    stop = threading.Event()
    head.start(stop)
    try:
        assert head.exhausted.wait(5)
        assert any(f.startswith("colour camera: colour camera 1 stopped") for f in head.take_faults())
    finally:
        stop.set()
        head.join()
    j, p = joiner()
    j.add_laser(laser(500))
    p.done = True                          # the colour head's source has ended: nobody waits for it
    (out,) = j.ready()
    assert out.record["missing_reason"].startswith("the colour head stopped")


def test_a_free_running_colour_camera_is_refused():
    from stripeline.edge.camera import CameraError, open_colour_source

    with pytest.raises(CameraError, match="must be triggered by the MCU's CAPTURE output"):
        open_colour_source({"source": "device", "device": 7, "hardware_triggered": False})
    with pytest.raises(CameraError, match="runs inside `stripeline demo`"):
        open_colour_source({"source": "renderer"})

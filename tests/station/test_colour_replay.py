"""A recording with colour shots (docs/recording.md) replayed through the station: both heads measure every part
through the same pipeline as live, a covered colour shot is published with the colour head named as missing, and
the colour head's height map and cloud go out beside the part. Ground truth from the renderers."""

import csv
import dataclasses
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import TOKEN, wait_for  # noqa: E402

from stripeline.edge.daemon.config import StationConfig  # noqa: E402
from stripeline.edge.daemon.station import Station  # noqa: E402
from stripeline.edge.errors import RecordingError  # noqa: E402
from stripeline.edge.recording import Recording, RecordingWriter  # noqa: E402
from stripeline.edge.camera.replay import ColourRecordingSource  # noqa: E402
from stripeline.edge.camera.base import CameraError  # noqa: E402
from stripeline.proto import payloads  # noqa: E402
from stripeline.proto.session import close_session, open_session  # noqa: E402
from stripeline.sim import colour_head as ch  # noqa: E402
from stripeline.sim.laser_parts import PartSpec  # noqa: E402
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, write_scan  # noqa: E402

SPEED = 80.0
HEAD_OFFSET_MM = 90.0           # the colour head's axis, downstream of the laser line


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Three parts scanned by the laser; the colour head's shot of each, written by hand in the documented format
    (colour/NNNNNN.png + colour.csv), the second with the lens covered."""
    out = tmp_path_factory.mktemp("colour-rec")
    parts = [PartSpec("cylinder", x_mm=-6.0, y_mm=0.0, radius_mm=17.0, height_mm=20.0),
             PartSpec("cylinder", x_mm=4.0, y_mm=0.0, radius_mm=17.0, height_mm=22.0, slope_deg=12.0, slope_dir_deg=40.0),
             PartSpec("cylinder", x_mm=0.0, y_mm=0.0, radius_mm=17.0, height_mm=24.0, slope_deg=30.0, slope_dir_deg=200.0)]
    laid, y = [], 30.0
    for p in parts:                      # one after the other along the belt, 30 mm apart
        laid.append(dataclasses.replace(p, y_mm=y + p.radius_mm))
        y += 2 * p.radius_mm + 30.0
    calibration = paper_calibration(image_size=(376, 240), mm_per_px=0.42)
    truth = write_scan(out, calibration, laid, BeltMotion(speed_mm_s=SPEED, wobble=0.0))
    mpc, offset = truth["mm_per_count"], truth["map_offset_mm"]
    rig = dataclasses.replace(ch.HeadRig(), head_offset_mm=HEAD_OFFSET_MM)
    calibration["colour_head"] = ch.truth_section(rig, mpc)
    (out / "calibration.json").write_text(json.dumps(calibration))
    pattern = _pattern(rig)
    rec = Recording(out)
    last = rec.records[-1]
    (out / "colour").mkdir()
    rows, shots = [], []
    for i, p in enumerate(laid):
        in_map = dataclasses.replace(p, y_mm=p.y_mm + offset)
        scene = ch.part_scene(rig, [in_map], mm_per_count=mpc, seed=i, covered="lens" if i == 1 else None)
        image = ch.render_shot(rig, scene, pattern, supersample=1).image
        t_us = last.t_us + int((scene.fire_count - last.encoder) * mpc / SPEED * 1e6)
        cv2.imwrite(str(out / "colour" / f"{i:06d}.png"), image[:, :, ::-1])     # PNG files hold BGR for cv2
        rows.append([i, t_us, scene.fire_count])
        shots.append((scene.fire_count, image))
    with (out / "colour.csv").open("w", newline="") as f:
        csv.writer(f).writerows([["index", "t_us", "count"], *rows])
    return out, truth, shots


def _pattern(rig):
    from stripeline.edge.oneshot.transitions import transition_pattern
    return transition_pattern(proj_width=rig.proj_size[0], proj_height=rig.proj_size[1]).to_image()


def write_config(tmp_path, rec_dir, port, colour="wait_s = 30.0"):
    text = f"""
station = "colour1"
calibration = "{rec_dir / 'calibration.json'}"
store = "{tmp_path / 'parts.sqlite'}"
[camera]
source = "recording"
path = "{rec_dir}"
pace = "fast"
[colour]
{colour}
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
token = "{TOKEN}"
"""
    path = tmp_path / "station.toml"
    path.write_text(text)
    path.chmod(0o600)
    return path


def test_the_recording_reads_its_colour_shots_with_their_counts(recording):
    rec_dir, _, shots = recording
    rec = Recording(rec_dir)
    assert [r.encoder for r in rec.colour_records] == [c for c, _ in shots]
    assert np.array_equal(rec.load_colour(0), shots[0][1])                  # RGB back, exactly (PNG is lossless)
    frames = list(ColourRecordingSource(rec_dir, pace="fast").frames(__import__("threading").Event()))
    assert [f.encoder for f in frames] == [c for c, _ in shots] and frames[2].image.shape == shots[2][1].shape


def test_the_writer_round_trips_colour_shots_and_refuses_a_bad_one(tmp_path):
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 255, (6, 8, 3), dtype=np.uint8) for _ in range(3)]
    with RecordingWriter(tmp_path) as w:
        for i in range(4):
            w.write(np.zeros((4, 4), np.uint8), 1000 * i, 10 * i)
        for i, image in enumerate(images):
            w.write_colour(image, 1500 * i, 100 + 7 * i)
        with pytest.raises(RecordingError, match="H x W x 3 uint8"):
            w.write_colour(np.zeros((6, 8), np.uint8), 9000, 200)
    rec = Recording(tmp_path)
    assert [(r.index, r.t_us, r.encoder) for r in rec.colour_records] == [(0, 0, 100), (1, 1500, 107), (2, 3000, 114)]
    assert all(np.array_equal(rec.load_colour(i), images[i]) for i in range(3))
    # the colour log is checked like the frame log, naming its file and row
    (tmp_path / "colour.csv").write_text("index,t_us,count\n0,0,100\n1,1500,90\n")
    with pytest.raises(RecordingError, match=r"colour\.csv: row 3: encoder counts run backwards"):
        Recording(tmp_path)
    (tmp_path / "colour.csv").write_text("index,t_us,encoder\n")
    with pytest.raises(RecordingError, match=r"colour\.csv: row 1: header must be index,t_us,count"):
        Recording(tmp_path)
    (tmp_path / "colour.csv").unlink()
    assert Recording(tmp_path).colour_records == []
    with pytest.raises(CameraError, match="no colour shots"):
        ColourRecordingSource(tmp_path)


def test_replay_measures_every_part_with_both_heads_and_names_the_covered_one(tmp_path, recording):
    rec_dir, truth, _ = recording
    port = 17553
    # the head fires (the counts in colour.csv) where the renderer's head stands: HEAD_OFFSET_MM past the laser
    gate_to_head = round(HEAD_OFFSET_MM / truth["mm_per_count"])
    config = StationConfig.load(write_config(tmp_path, rec_dir, port, f"wait_s = 30.0\ngate_to_head = {gate_to_head}"))
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    parts, maps, clouds = [], [], []
    subs = [host.declare_subscriber("stripeline/colour1/part", lambda s: parts.append(s.payload.to_bytes())),
            host.declare_subscriber("stripeline/colour1/colour/heightmap",
                                    lambda s: maps.append((s.attachment.to_bytes(), s.payload.to_bytes()))),
            host.declare_subscriber("stripeline/colour1/colour/cloud",
                                    lambda s: clouds.append((s.attachment.to_bytes(), s.payload.to_bytes())))]
    try:
        with Station(config) as station:
            assert station.daemon.finished.wait(240), "the replay did not finish"
            assert wait_for(lambda: len(parts) >= 3 and station.store.pending_count() == 0, 30)
            counters = station.daemon.status()["counters"]
    finally:
        for s in subs:
            s.undeclare()
        close_session(host)
    got = sorted((payloads.parse_part(p, "colour1") for p in parts), key=lambda p: p["seq"])
    assert len(got) == 3, [p.get("missing_reason") for p in got]
    want = truth["parts"]
    for part, t in zip(got, want):
        assert part["class"] == t["class"] and part["class_head"] == "laser"
        assert part["heads"]["laser"]["max_height_mm"] == pytest.approx(t["max_height_mm"], abs=0.5)
    first, covered, third = got
    print("colour replay:", [(p["heads"].get("colour", {}).get("max_height_mm"), p["heads"]["laser"]["max_height_mm"],
                              p["heads"].get("colour", {}).get("volume_mm3"), p["heads"]["laser"]["volume_mm3"],
                              t["max_height_mm"], t["volume_mm3"]) for p, t in zip(got, want)])
    for part, t in ((first, want[0]), (third, want[2])):
        colour = part["heads"]["colour"]
        assert "missing_head" not in part
        assert colour["max_height_mm"] == pytest.approx(t["max_height_mm"], abs=2.5)
        # (the accuracy targets are bench/bench_colour.py's: here, that the station carries the right part's)
        assert colour["volume_mm3"] == pytest.approx(t["volume_mm3"], rel=0.15)
        assert colour["class"] == t["class"] and colour["points"] > 1000
        assert part["agreement"]["max_height_mm"] == pytest.approx(colour["max_height_mm"] - part["max_height_mm"], abs=1e-3)
    assert covered["missing_head"] == "colour" and "covered" in covered["missing_reason"]
    assert list(covered["heads"]) == ["laser"]
    assert counters["colour_parts"] == 2 and counters["colour_missing"] == 1 and counters["colour_dropped"] == 0
    assert counters["colour_hit_rate"] == pytest.approx(2 / 3, abs=1e-3)
    # the colour head's views of the two it measured, on the laser map's grid, named by the part's seq
    metas = {}
    for att, blob in maps:
        meta = payloads.parse_heightmap_attachment(att)
        cells = np.asarray(payloads.decode_heightmap(meta, blob)).reshape(meta["shape"])
        metas[meta["seq"]] = meta
        with np.errstate(invalid="ignore"):
            top = cells[cells > 5.0]            # the part's cells (the patch's border is belt)
        assert np.median(top) == pytest.approx(got[meta["seq"] - 1]["heads"]["colour"]["mean_height_mm"], abs=1.0)
    assert sorted(metas) == [first["seq"], third["seq"]]
    assert metas[first["seq"]]["pitch_mm"] == pytest.approx([station.pipeline.builder.pitch] * 2)   # the laser's grid
    for att, blob in clouds:
        meta = payloads.parse_cloud_attachment(att)
        xyz = np.asarray(payloads.decode_cloud(meta, blob)).reshape(-1, 3)
        assert 100 < len(xyz) <= 5000 and np.nanmax(xyz[:, 2]) > 15.0
    assert len(clouds) == 2


def test_stripeline_replay_reconstructs_the_colour_shots_beside_the_laser_scan(tmp_path, recording):
    from stripeline.edge.replay import replay

    rec_dir, truth, shots = recording
    scan = replay(rec_dir, tmp_path / "out", progress=False)
    assert [s["capture_count"] for s in scan["colour_shots"]] == [c for c, _ in shots]
    assert [s["measured"] for s in scan["colour_shots"]] == [True, False, True]
    assert "covered" in scan["colour_shots"][1]["reason"]
    assert len(scan["parts"]) == 3
    first, covered, third = scan["parts"]
    for part, t in ((first, truth["parts"][0]), (third, truth["parts"][2])):
        assert part["heads"]["colour"]["max_height_mm"] == pytest.approx(t["max_height_mm"], abs=2.5)
        assert part["heads"]["colour"]["capture_count"] in (shots[0][0], shots[2][0]) and "agreement" in part
    assert covered["missing_head"] == "colour" and "colour_shots" in covered["missing_reason"]
    assert json.loads((tmp_path / "out" / "scan.json").read_text())["colour_shots"][0]["measured"] is True

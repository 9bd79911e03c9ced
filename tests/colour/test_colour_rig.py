"""Rig-to-belt calibration of the colour head on rendered shots: the transform against the rig's truth, the
command writing the calibration section the daemon loads, and bad shots files and sections refused."""

import json
import math

import cv2
import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.colour.head import ColourHead
from stripeline.edge.colour.rig import ColourRig, ColourRigError
from stripeline.edge.colour.rig_calibrate import TargetShot, calibrate_rig
from stripeline.edge.errors import CalibrationError
from stripeline.edge.oneshot.procam import from_fields
from stripeline.proto.cli import main
from stripeline.sim.colour_head import calibration_shots, truth_section
from stripeline.sim.laser_scene import paper_calibration


@pytest.fixture(scope="module")
def shots(head_rig, pattern_image, mm_per_count):
    return calibration_shots(head_rig, pattern_image, mm_per_count=mm_per_count, places=(-35.0, 30.0))


def _targets(shots):
    return [TargetShot(img, count, xy, h) for img, count, xy, h in shots[1]]


def test_calibration_recovers_the_rigs_truth(head_rig, pattern, shots, mm_per_count, colour_rig):
    procam = from_fields(head_rig.procam(), "truth")
    rig, report = calibrate_rig(procam, pattern, shots[0], _targets(shots), mm_per_count)
    R, t = head_rig.cam_to_map(0, mm_per_count)
    angle = math.degrees(math.acos(min(1.0, (np.trace(R.T @ rig.rotation) - 1) / 2)))
    assert angle < 0.3
    assert np.abs(rig.translation - t).max() < 0.5
    assert report["ok"] and report["residual_mm"] < 0.6 and report["belt_rms_mm"] < 0.15
    assert abs(rig.offset_counts - colour_rig.offset_counts) < 10  # 0.5 mm of belt
    for shot in report["per_shot"]:
        assert abs(shot["height_difference_mm"]) < 0.2


def test_calibration_needs_two_places(head_rig, pattern, shots, mm_per_count):
    procam = from_fields(head_rig.procam(), "truth")
    with pytest.raises(ColourRigError, match="at least two"):
        calibrate_rig(procam, pattern, shots[0], _targets(shots)[:1], mm_per_count)
    one = _targets(shots)[0]
    with pytest.raises(ColourRigError, match="20 mm apart"):
        calibrate_rig(procam, pattern, shots[0], [one, one], mm_per_count)
    with pytest.raises(ColourRigError, match="bare belt"):
        calibrate_rig(procam, pattern, [], _targets(shots), mm_per_count)


def _write(tmp_path, head_rig, shots, entries=None):
    from stripeline.edge.oneshot.procam import ProcamCalibration  # noqa: F401 (the file format's home)

    from_fields(head_rig.procam(), "truth").save(tmp_path / "procam.yml")
    (tmp_path / "calibration.json").write_text(json.dumps(paper_calibration(mm_per_count=0.05)))
    cv2.imwrite(str(tmp_path / "belt.png"), cv2.cvtColor(shots[0][0], cv2.COLOR_RGB2BGR))
    rows = []
    for i, (img, count, xy, h) in enumerate(shots[1]):
        cv2.imwrite(str(tmp_path / f"t{i}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        rows.append({"image": f"t{i}.png", "count": count, "laser_centroid_mm": list(xy), "laser_max_height_mm": h})
    (tmp_path / "shots.json").write_text(json.dumps({"shots": rows if entries is None else entries}))
    return ["calibrate", "colour-rig", "--calib", str(tmp_path / "calibration.json"), "--procam",
            str(tmp_path / "procam.yml"), "--belt", str(tmp_path / "belt.png"), "--shots", str(tmp_path / "shots.json")]


def test_command_writes_the_section_the_daemon_loads(tmp_path, capsys, head_rig, pattern, shots, part_shots, pitch):
    argv = _write(tmp_path, head_rig, shots)
    assert main(argv + ["--json", "--quiet"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["residual_mm"] < 0.6 and len(report["per_shot"]) == 2
    calib = Calibration.load(tmp_path / "calibration.json")
    rig = ColourRig.from_calibration(calib)
    assert rig is not None and rig.quality["residual_mm"] == report["residual_mm"]
    # the calibrated head measures a part as the true one does
    kind, parts, scene, image, truth = part_shots[0]
    res = ColourHead(rig, pattern, pitch_mm=pitch).process(image, scene.fire_count)
    assert res.ok and abs(res.measurements["max_height_mm"] - truth["max_height_mm"]) < 0.3
    assert abs(res.measurements["volume_mm3"] / truth["volume_mm3"] - 1) < 0.03
    # text report
    assert main(argv + ["--out", str(tmp_path / "again.json"), "--quiet"]) == 0
    assert "centroid residual RMS" in capsys.readouterr().out


@pytest.mark.parametrize("entries, message", [
    ([{"image": "t0.png", "laser_centroid_mm": [0, 0]}], "give 2.."),
    ([{"image": "t0.png", "laser_centroid_mm": [0, 0]}] * 2, "'count' must be a whole encoder count"),
    ([{"image": "t0.png", "count": 5, "laser_centroid_mm": [0, "x"]}] * 2, "laser_centroid_mm"),
    ([{"image": "t0.png", "count": 5, "laser_centroid_mm": [0, 1], "speed": 3}] * 2, "unknown field"),
    ([{"image": "none.png", "count": 5, "laser_centroid_mm": [0, 1]}] * 2, "cannot read this image"),
])
def test_command_refuses_bad_shots_files(tmp_path, capsys, head_rig, shots, entries, message):
    argv = _write(tmp_path, head_rig, shots, entries)
    assert main(argv + ["--quiet"]) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_bad_sections_are_refused(head_rig, mm_per_count):
    good = truth_section(head_rig, mm_per_count)
    cases = [({**good, "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}, "not a rotation"),
             ({**good, "rotation": [[1, 0, 0], [0, 1, 0]]}, "rotation"),
             ({**good, "translation": [0, 0, float("nan")]}, "translation"),
             ({**good, "translation": [0, 0, -400.0]}, "above the belt"),
             ({k: v for k, v in good.items() if k != "procam"}, "'procam'"),
             ({**good, "extra": 1}, "unknown field"),
             ({**good, "procam": {**good["procam"], "T": [0, 0, 0]}}, "'T'"),
             ("colour", "must be an object")]
    for section, message in cases:
        with pytest.raises(ColourRigError, match=message):
            ColourRig.from_dict(section, mm_per_count)
    data = paper_calibration(mm_per_count=0.05) | {"colour_head": cases[0][0]}
    with pytest.raises(CalibrationError, match="colour_head.rotation"):
        Calibration.from_dict(data)

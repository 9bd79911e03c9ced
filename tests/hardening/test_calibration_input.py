"""Hostile or mistaken calibration files: refused with a message naming the file, the field and what to do.

No traceback, no silent wrong geometry: wrong types, numbers too big for a float, a laser plane behind the
camera, lens coefficients that fold the image, and a motion per count that cannot be this station's.
"""

import json
import re

import numpy as np
import pytest

from stripeline.edge.calib.check import check_file
from stripeline.edge.calibration import Calibration
from stripeline.edge.errors import CalibrationError
from stripeline.proto.cli import main
from stripeline.sim.laser_scene import paper_calibration


def brown_paper(**changes) -> dict:
    """Paper 001's station with a Brown lens (its own file is the division model)."""
    data = paper_calibration()
    data.pop("division_kappa")
    data.update({"distortion_model": "brown", "dist_coeffs": [-0.1, 0.02, 0.0, 0.0, 0.0]} | changes)
    return data


def write(tmp_path, data, raw: str | None = None):
    path = tmp_path / "calibration.json"
    path.write_text(raw if raw is not None else json.dumps(data))
    return path


def refused(tmp_path, data=None, *, raw=None, words=()):
    """The loader and `calibrate check` both refuse the file, naming what is wrong, and check exits 1."""
    path = write(tmp_path, data, raw)
    with pytest.raises(CalibrationError) as exc:
        Calibration.load(path)
    message = str(exc.value)
    assert str(path) in message and all(w in message for w in words), message
    findings = check_file(path)
    errors = [f for f in findings if f["level"] == "error"]
    assert errors, findings
    assert main(["calibrate", "check", str(path)]) == 1
    return message, errors


def test_the_paper_station_is_accepted(tmp_path):
    """The baseline the refusals below are measured against."""
    for data in (paper_calibration(), brown_paper()):
        path = write(tmp_path, data)
        Calibration.load(path)
        assert not [f for f in check_file(path) if f["level"] == "error"]


@pytest.mark.parametrize("kappa", ["strong", [0.1], {"k": 1}, True, None])
def test_division_kappa_of_the_wrong_type(tmp_path, kappa):
    data = paper_calibration() | {"division_kappa": kappa}
    refused(tmp_path, data, words=("'division_kappa'", "number"))


@pytest.mark.parametrize("quality", ["good", [1, 2], 3, {"camera": [1]}, {"camera": {"rms_px": "low"}}])
def test_quality_of_the_wrong_type(tmp_path, quality):
    data = paper_calibration() | {"quality": quality}
    refused(tmp_path, data, words=("'quality",))


@pytest.mark.parametrize("where", ["d", "image_size", "camera_matrix", "dist_coeffs", "motion_per_count", "kappa"])
def test_a_number_too_big_for_a_float(tmp_path, where):
    data = paper_calibration()
    huge = "1" + "0" * 400  # 10**400: valid JSON, an int Python cannot turn into a float
    text = json.dumps(data)
    marker = {"d": ('"d": 160.94744111674234', f'"d": {huge}'),
              "image_size": ("[752, 480]", f"[{huge}, 480]"),
              "camera_matrix": ("1714.2857142857144, 0.0, 375.7", f"{huge}, 0.0, 375.7"),
              "dist_coeffs": ('"dist_coeffs": [0.0,', f'"dist_coeffs": [{huge},'),
              "motion_per_count": ("[6.111246908836283e-05,", f"[{huge},"),
              "kappa": ("-0.244", huge)}[where]
    assert marker[0] in text
    message, _ = refused(tmp_path, raw=text.replace(marker[0], marker[1]))
    assert "too large" in message or "finite" in message, message


def test_a_flipped_laser_normal_is_refused(tmp_path):
    data = paper_calibration()
    data["laser_plane"]["normal"] = [-v for v in data["laser_plane"]["normal"]]  # the sheet now lies behind
    message, _ = refused(tmp_path, data, words=("'laser_plane'", "behind the camera"))
    assert "sign" in message


def test_a_laser_sheet_that_meets_the_belt_out_of_view_is_refused(tmp_path):
    data = paper_calibration()
    data["laser_plane"]["d"] = 60.0  # still in front of the camera, but it crosses the belt far outside the image
    refused(tmp_path, data, words=("'laser_plane'", "belt", "image"))


def test_the_camera_looking_away_from_the_belt_is_refused(tmp_path):
    data = paper_calibration()
    data["belt_plane"] = {"normal": [0.0, 0.9992, 0.04], "d": -359.7}  # belt beside the camera, not below
    refused(tmp_path, data, words=("'belt_plane'",))


@pytest.mark.parametrize("dist", [[1000, 0, 0, 0, 0], [0, 0, 0, 0, 1e6], [-3, 0, 0, 0, 0], [0, 0, 0.5, 0, 0],
                                  [1e300, 0, 0, 0, 0], [0, -200, 0, 0, 0]])
def test_extreme_brown_coefficients_are_unusable(tmp_path, dist):
    """Coefficients that fold or crush the image: the belt map built on them would be unbounded."""
    message, errors = refused(tmp_path, brown_paper(dist_coeffs=dist), words=("'dist_coeffs'",))
    assert any("'dist_coeffs'" in f["message"] for f in errors), errors
    assert "stripeline calibrate camera" in message


@pytest.mark.parametrize("kappa", [-30.0, 40.0])
def test_extreme_division_kappa_is_unusable(tmp_path, kappa):
    refused(tmp_path, paper_calibration() | {"division_kappa": kappa}, words=("'division_kappa'",))


def test_every_accepted_lens_keeps_the_belt_map_bounded():
    """What the loader lets through gives a scan grid of the order of the image width (no GiB allocation)."""
    from stripeline.edge.laser.scan import ScanBuilder

    rng = np.random.default_rng(5)
    accepted = 0
    for _ in range(12):
        dist = list(rng.normal(0, [2, 20, 0.05, 0.05, 100]))
        try:
            calib = Calibration.from_dict(brown_paper(dist_coeffs=dist))
        except CalibrationError as exc:
            assert "'dist_coeffs'" in str(exc)
            continue
        accepted += 1
        builder = ScanBuilder(calib)
        assert len(builder.grid_x) <= 8 * max(calib.image_size), (dist, len(builder.grid_x))
    assert accepted >= 3


@pytest.mark.parametrize("size", [[10**9, 480], [70000, 70000], [752.5, 480], [True, 480]])
def test_image_size_beyond_a_camera_is_refused(tmp_path, size):
    data = paper_calibration() | {"image_size": size}
    data["camera_matrix"][0][2] = 10.0
    data["camera_matrix"][1][2] = 10.0
    refused(tmp_path, data, words=("'image_size'",))


@pytest.mark.parametrize("factor", [10.0, 1e-12, 1e-6])
def test_implausible_motion_per_count_is_refused(tmp_path, factor):
    data = paper_calibration()
    data["motion_per_count"] = [v * factor for v in data["motion_per_count"]]
    message, _ = refused(tmp_path, data, words=("'motion_per_count'",))
    assert "per count" in message and "stripeline calibrate motion" in message


def test_motion_per_count_edited_after_its_calibration_is_refused(tmp_path):
    data = paper_calibration()
    data["quality"] = {"motion": {"mm_per_count": 0.05}}
    Calibration.from_dict(data)
    data["motion_per_count"] = [v * 2 for v in data["motion_per_count"]]  # 0.1 mm/count: plausible alone
    refused(tmp_path, data, words=("'motion_per_count'", "quality.motion"))


def test_check_reads_a_file_that_is_not_utf8(tmp_path):
    path = tmp_path / "calibration.json"
    path.write_bytes(b'{"image_size": [\xff\xfe]}')
    findings = check_file(path)
    assert findings and findings[0]["level"] == "error" and "UTF-8" in findings[0]["message"]
    assert main(["calibrate", "check", str(path)]) == 1


def test_save_to_a_folder_says_so(tmp_path):
    calib = Calibration.from_dict(paper_calibration())
    with pytest.raises(CalibrationError, match="is a folder"):
        calib.save(tmp_path)
    with pytest.raises(CalibrationError, match="is not a folder"):
        calib.save(write(tmp_path, {}) / "inside.json")


def test_calibrate_out_at_a_folder_is_refused_before_any_work(tmp_path, capsys):
    camera = write(tmp_path, paper_calibration())
    code = main(["calibrate", "belt", str(tmp_path / "x.png"), "--board", "chessboard:9x6:25", "--camera", str(camera),
                 "--out", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and "is a folder" in err and "Traceback" not in err, err


def test_calibrate_camera_with_a_folder_as_an_image(tmp_path, capsys):
    code = main(["calibrate", "camera", str(tmp_path), "--board", "chessboard:9x6:25", "--out",
                 str(tmp_path / "c.json"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and str(tmp_path) in err and "Traceback" not in err, err


@pytest.mark.parametrize("spec, words", [
    ("chessboard:9x6:inf", "the square must be 0.1..1000 mm"), ("chessboard:9x6:nan", "the square must be"),
    ("chessboard:9x6:1e400", "the square must be"), ("chessboard:9x6:1e-9", "the square must be"),
    ("charuco:5x7:40:inf:DICT_6X6_250", "a marker smaller"), ("chessboard:9x6:0x10", "lengths numbers in mm"),
    ("chessboard:100000x100000:1", "at most 200 corners or squares a side")])
def test_board_spec_out_of_range(spec, words, tmp_path, capsys):
    from stripeline.edge.calib.board import Board, BoardError

    with pytest.raises(BoardError, match=re.escape(words)):
        Board.parse(spec)
    image = tmp_path / "view.png"
    image.write_bytes(b"")
    code = main(["calibrate", "camera", str(image), "--board", spec, "--out", str(tmp_path / "c.json"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and f"board {spec!r}" in err and words in err and "Traceback" not in err, err

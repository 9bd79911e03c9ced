"""Real image sets against their published references (see each data set's README for the figures)."""

import contextlib
import io
import json

import cv2
import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.proto.cli import main
from stripeline.edge.errors import CalibrationError
from stripeline.edge.calib.board import Board
from stripeline.edge.calib.detect import detect, load_image
from stripeline.edge.calib.laser_line import laser_signal, line_centres
from stripeline.edge.calib.laser_plane import line_inliers


def run_json(argv):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(argv + ["--json", "--quiet"])
    return code, json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def stereo_left(shared_dir):
    return sorted((shared_dir / "data" / "opencv_stereo_chessboard").glob("left*.jpg"))


def test_opencv_chessboard_matches_published_reference(stereo_left, tmp_path):
    assert len(stereo_left) == 13
    out = tmp_path / "cam.json"
    # The reference (left_intrinsics.yml) was made with CALIB_FIX_ASPECT_RATIO, as --fix-aspect does.
    code, rep = run_json(["calibrate", "camera", *map(str, stereo_left), "--board", "chessboard:9x6:25",
                          "--fix-aspect", "--out", str(out)])
    assert code == 0
    assert rep["views_used"] == 13 and rep["views_rejected"] == 0
    assert 0.38 <= rep["rms_px"] <= 0.42  # reference 0.39259
    assert abs(rep["fx"] - 535.9157) < 1.0 and abs(rep["fy"] - 535.9157) < 1.0
    assert abs(rep["cx"] - 342.2832) < 1.5 and abs(rep["cy"] - 235.5708) < 1.5
    assert rep["dist_coeffs"][0] == pytest.approx(-0.26637, abs=0.01)
    worst = max(rep["per_view"], key=lambda v: v["rms_px"])
    assert worst["name"] == "left02.jpg" and worst["rms_px"] == pytest.approx(1.18, abs=0.1)
    saved = json.loads(out.read_text())
    assert saved["quality"]["camera"]["rms_px"] == rep["rms_px"]
    # A camera-only file is not enough to measure with: the pipeline's loader names what is missing.
    with pytest.raises(CalibrationError, match="laser_plane"):
        Calibration.load(out)


def test_camera_step_keeps_the_other_steps_and_says_so(stereo_left, tmp_path):
    out = tmp_path / "cal.json"
    out.write_text(json.dumps({
        "image_size": [640, 480], "camera_matrix": [[500, 0, 320], [0, 500, 240], [0, 0, 1]],
        "dist_coeffs": [0, 0, 0, 0, 0], "laser_plane": {"normal": [0, 0.866, -0.5], "d": -150},
        "belt_plane": {"normal": [0, 0, -1], "d": -300}, "motion_per_count": [0, 0.05, 0], "station": "A3"}))
    code, rep = run_json(["calibrate", "camera", *map(str, stereo_left[:6]), "--board", "chessboard:9x6:25",
                          "--out", str(out)])
    assert code == 0 and "re-run those steps" in rep["note"]
    calib = Calibration.load(out)  # complete again, with the new camera
    assert calib.camera_matrix[0, 0] == pytest.approx(rep["fx"]) and calib.extras == {"station": "A3"}
    assert calib.laser_plane.d == pytest.approx(-150, rel=1e-3)


def test_opencv_chessboard_division_model(stereo_left, tmp_path):
    out = tmp_path / "cam.json"
    code, rep = run_json(["calibrate", "camera", *map(str, stereo_left), "--board", "chessboard:9x6:25",
                          "--fix-aspect", "--model", "division", "--out", str(out)])
    assert code == 0
    # One parameter instead of five: a little worse than Brown, the same camera.
    assert rep["brown_rms_px"] < rep["rms_px"] < 0.45
    assert abs(rep["fx"] - 535.9157) / 535.9157 < 0.005
    assert -0.4 < rep["division_kappa"] < -0.2  # barrel distortion: kappa < 0 in this convention
    saved = json.loads(out.read_text())
    assert saved["distortion_model"] == "division" and saved["division_kappa"] == pytest.approx(rep["division_kappa"])


def test_opencv_charuco_all_corners_and_rms(shared_dir, tmp_path):
    images = sorted((shared_dir / "data" / "opencv_charuco_5x7").glob("img_*.jpg"))
    board = Board.parse("charuco:5x7:40:20:DICT_6X6_250")
    for path in images:
        det = detect(load_image(path), board, path.name)
        assert det.ok and len(det.image_points) == 24 and det.extra["markers"] == 17
        assert sorted(det.ids) == list(range(24))
    code, rep = run_json(["calibrate", "camera", *map(str, images), "--board", board.spec, "--out",
                          str(tmp_path / "c.json")])
    assert code == 0 and rep["views_used"] == 4
    assert 0.16 <= rep["rms_px"] <= 0.20  # reference 0.18235
    assert abs(rep["fx"] / 452.511 - 1) < 0.10  # four near-frontal views: f is ill-conditioned (README)


@pytest.fixture(scope="module")
def iti(shared_dir):
    root = shared_dir / "data" / "iti_laser_charuco_stepboard"
    off, on = load_image(root / "charuco_board.png"), load_image(root / "charuco_board_laser.png")
    faces = []
    for spec in ("charuco:7x5:25:19:DICT_4X4_50", "charuco:7x5:25:19:DICT_5X5_50"):
        det = detect(off, Board.parse(spec), spec)
        assert det.ok and len(det.image_points) == 24
        homography, _ = cv2.findHomography(det.image_points, det.object_points[:, :2])
        mask = np.zeros(off.shape[:2], np.uint8)
        cv2.fillConvexPoly(mask, cv2.convexHull(det.image_points.astype(np.int32)), 1)
        faces.append((homography, mask.astype(bool)))
    return on, off, faces


def straightness_mm(centres, homography):
    xy = cv2.perspectiveTransform(centres.reshape(-1, 1, 2).astype(np.float64), homography).reshape(-1, 2)
    inl = line_inliers(xy, 0.5, np.random.default_rng(0))
    c = xy[inl].mean(axis=0)
    _, _, vt = np.linalg.svd(xy[inl] - c)
    return float(np.sqrt(np.mean(((xy[inl] - c) @ vt[1]) ** 2))), int(inl.sum()), len(xy)


def test_iti_laser_line_straight_on_each_face(iti):
    on, off, faces = iti
    # README baseline (per-row argmax + parabola): 0.091 mm and 0.060 mm; ours must not be worse.
    for (homography, mask), baseline in zip(faces, (0.091, 0.060)):
        rms, inliers, total = straightness_mm(line_centres(laser_signal(on, off), mask), homography)
        assert total > 250 and inliers == total
        assert rms <= baseline


def test_iti_laser_found_without_laser_off_image(iti):
    on, _, faces = iti
    for homography, mask in faces:
        rms, inliers, total = straightness_mm(line_centres(laser_signal(on), mask), homography)
        assert inliers > 240 and inliers >= 0.85 * total
        assert rms < 0.15


def test_progress_goes_to_stderr_and_the_report_to_stdout(stereo_left, tmp_path, capsys):
    assert main(["calibrate", "camera", *map(str, stereo_left[:4]), "--board", "chessboard:9x6:25",
                 "--out", str(tmp_path / "c.json")]) == 0
    captured = capsys.readouterr()
    assert "detecting chessboard in left01.jpg (1/4)" in captured.err
    assert captured.out.startswith("camera (brown, chessboard:9x6:25): RMS") and "coverage" in captured.out

"""Camera calibration on rendered views: board specs, rejected views and why, the division model against truth."""

import cv2
import numpy as np
import pytest

from stripeline.edge.calib.board import Board, BoardError
from stripeline.edge.calib.camera import CameraCalibrationError, calibrate_camera
from stripeline.edge.calib.detect import detect
from stripeline.sim.calib_render import CalibRenderer, camera_poses, pose, station_camera


@pytest.mark.parametrize("spec, message", [
    ("chessboard:9x6", "expected 3"),
    ("chessboard:9by6:25", "COLSxROWS"),
    ("charuco:5x7:40:50:DICT_6X6_250", "marker smaller"),
    ("charuco:5x7:40:20:DICT_9X9_1", "unknown ArUco dictionary"),
    ("circles:4x11:20", "unknown kind"),
])
def test_bad_board_specs_say_what_to_write(spec, message):
    with pytest.raises(BoardError, match=message):
        Board.parse(spec)


def test_board_corners_match_opencv():
    cb = Board.parse("chessboard:9x6:25")
    pts = cb.object_points()
    assert pts.shape == (54, 3) and np.allclose(pts[1] - pts[0], [25, 0, 0]) and np.allclose(pts[9] - pts[0], [0, 25, 0])
    ch = Board.parse("charuco:5x7:40:20:DICT_6X6_250")
    assert ch.corner_count == 24 and ch.object_points().shape == (24, 3)
    assert ch.spec == "charuco:5x7:40:20:DICT_6X6_250"


@pytest.fixture(scope="module")
def chess_views():
    board = Board.parse("chessboard:9x6:25")
    camera = station_camera()
    renderer = CalibRenderer(camera, board)
    rng = np.random.default_rng(4)
    views = [renderer.render(r, t, rng=rng) for r, t in camera_poses(board, camera, count=10, seed=5)]
    return board, camera, renderer, views


def test_rejected_views_come_with_reasons(chess_views):
    board, camera, renderer, views = chess_views
    blurred = cv2.GaussianBlur(views[0].image, (0, 0), 4.0)
    off_frame = renderer.render(*pose(0, 0, 0, (400, 0, 500), centre_on=board)).image
    oblique = renderer.render(*pose(52, 0, 0, (0, 0, 520), centre_on=board)).image
    dets = [detect(v.image, board, f"v{i}") for i, v in enumerate(views)]
    dets += [detect(blurred, board, "blurred"), detect(off_frame, board, "gone"), detect(oblique, board, "oblique")]
    assert dets[-3].reason.startswith("blur")
    assert dets[-2].reason.startswith("board not found")
    assert dets[-1].ok
    result = calibrate_camera(dets, max_tilt_deg=48)
    reasons = {r["name"]: r["reason"] for r in result.rejected}
    assert reasons["blurred"].startswith("blur") and reasons["gone"].startswith("board not found")
    assert reasons["oblique"].startswith("too oblique: board at 5")
    # The views with a tilt over 48 deg are gone; the rest calibrate the camera to truth.
    assert all(v["tilt_deg"] <= 48 for v in result.per_view)
    k, k_true = result.calibration.camera_matrix, camera.camera_matrix
    assert abs(k[0, 0] / k_true[0, 0] - 1) < 0.005


def test_too_few_views_is_refused_with_the_reasons(chess_views):
    board, _, _, views = chess_views
    dets = [detect(views[0].image, board, "a"), detect(np.zeros_like(views[0].image), board, "black")]
    with pytest.raises(CameraCalibrationError, match="only 1 usable view.*black: "):
        calibrate_camera(dets)


def test_pattern_model_keeps_the_calibration_true(chess_views):
    board, camera, _, views = chess_views
    dets = [detect(v.image, board, str(i)) for i, v in enumerate(views)]
    plain = calibrate_camera(dets)
    modelled = calibrate_camera(dets, pattern_model=True)
    f_true = camera.camera_matrix[0, 0]
    assert abs(modelled.calibration.camera_matrix[0, 0] / f_true - 1) < 0.005
    # RMS is measured against the detected corners in both cases, so it can only be equal or a little higher.
    assert modelled.rms_px >= plain.rms_px - 1e-6 and modelled.rms_px < 2 * plain.rms_px


def test_division_model_recovers_kappa_and_focal_length():
    board = Board.parse("chessboard:9x6:25")
    camera = station_camera("division")
    renderer = CalibRenderer(camera, board)
    rng = np.random.default_rng(8)
    dets = [detect(renderer.render(r, t, rng=rng).image, board, str(i))
            for i, (r, t) in enumerate(camera_poses(board, camera, count=12, seed=9))]
    result = calibrate_camera(dets, "division")
    cal = result.calibration
    assert cal.distortion_model == "division" and not np.any(cal.dist_coeffs)
    assert abs(cal.camera_matrix[0, 0] / camera.camera_matrix[0, 0] - 1) < 0.005
    assert abs(cal.camera_matrix[1, 1] / camera.camera_matrix[1, 1] - 1) < 0.005
    assert cal.division_kappa == pytest.approx(camera.division_kappa, rel=0.03)
    assert result.rms_px < 0.1
    # The division model is honoured where it is used: a pixel's ray goes through the true 3-D point.
    corners = dets[0].object_points
    r0, t0 = camera_poses(board, camera, count=12, seed=9)[0]
    truth = corners @ r0.T + t0
    rays = cal.rays(camera.project(truth))
    angle = np.degrees(np.arccos(np.sum(rays * truth, axis=1) / np.linalg.norm(rays, axis=1)
                                 / np.linalg.norm(truth, axis=1)))
    assert np.max(angle) < 0.02


def test_laser_found_directly_on_grey_chessboard(tmp_path):
    """No laser-off images, a monochrome camera: the print is modelled from the pose and removed."""
    import math

    from stripeline.edge.calib.laser_plane import calibrate_laser_plane
    from stripeline.sim.calib_render import station_laser_plane

    board = Board.parse("chessboard:9x6:25")
    camera = station_camera()
    laser = station_laser_plane()
    renderer = CalibRenderer(camera, board)
    rng = np.random.default_rng(6)
    pairs = []
    for i, (angles, z) in enumerate((((10, 5, 0), 470), ((-15, 10, 5), 520), ((20, -10, -5), 540))):
        view = renderer.render(*pose(*angles, (0, 0, z), centre_on=board), laser=laser, colour=False, rng=rng)
        assert view.image.ndim == 2
        path = tmp_path / f"on{i}.png"
        cv2.imwrite(str(path), view.image)
        pairs.append((path, None))
    plane, rep = calibrate_laser_plane(pairs, board, camera)
    assert rep["views_used"] == 3 and all(v["points"] > 200 for v in rep["per_view"])
    n = plane.normal if plane.normal @ laser.normal > 0 else -plane.normal
    d = plane.d if plane.normal @ laser.normal > 0 else -plane.d
    assert math.degrees(math.acos(min(1.0, n @ laser.normal))) < 0.1
    assert abs(d - laser.d) < 0.1

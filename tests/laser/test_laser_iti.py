"""Real data: the ITI step-board image pair; the extracted centre line is straight on each board face."""

import csv
import json

import cv2
import numpy as np

from stripeline.proto.cli import main

BASELINE_RMS_MM = {"primary": 0.091, "secondary": 0.060}  # the data set's README, a simple extractor


def _boards(image_path):
    gray = cv2.cvtColor(cv2.imread(str(image_path)), cv2.COLOR_BGR2GRAY)
    out = {}
    for name, dictionary in (("primary", cv2.aruco.DICT_4X4_50), ("secondary", cv2.aruco.DICT_5X5_50)):
        board = cv2.aruco.CharucoBoard((7, 5), 25.0, 19.0, cv2.aruco.getPredefinedDictionary(dictionary))
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
        assert ids is not None and len(ids) >= 20, f"{name} board not found"
        plane = board.getChessboardCorners()[ids.ravel()][:, :2]
        homography, _ = cv2.findHomography(corners.reshape(-1, 2), plane)
        out[name] = (homography, cv2.convexHull(corners.reshape(-1, 2).astype(np.float32)))
    return out


def test_centre_line_is_straight_on_each_face(shared_dir, tmp_path):
    data = shared_dir / "data" / "iti_laser_charuco_stepboard"
    assert main(["replay", str(data), "--out", str(tmp_path)]) == 0
    scan = json.loads((tmp_path / "scan.json").read_text())
    assert scan["mode"] == "still-pair" and scan["line_along"] == "rows"
    with (tmp_path / "centreline.csv").open() as handle:
        pts = np.array([[float(r["u"]), float(r["v"])] for r in csv.DictReader(handle)], dtype=np.float32)
    assert len(pts) > 1000
    for name, (homography, hull) in _boards(data / "charuco_board.png").items():
        inside = np.array([cv2.pointPolygonTest(hull, (float(u), float(v)), False) > 0 for u, v in pts])
        assert inside.sum() >= 250, name
        board = cv2.perspectiveTransform(pts[inside].reshape(-1, 1, 2).astype(np.float64), homography).reshape(-1, 2)
        centred = board - board.mean(axis=0)
        normal = np.linalg.svd(centred)[2][1]
        rms = float(np.sqrt(np.mean((centred @ normal) ** 2)))
        assert rms < BASELINE_RMS_MM[name], f"{name}: {rms:.3f} mm RMS off a straight line"

"""Light-plane calibration: laser points on the board plane of each pose, then a robust plane fit."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..calibration import Calibration, Plane, intersect_plane
from ..errors import StripelineError
from .board import Board
from .board_view import board_albedo
from .detect import detect, load_image
from .laser_line import laser_signal, line_centres
from .plane_fit import PlaneFitError, fit_plane
from .pose import PoseError, board_pose

MIN_LINE_POINTS = 20


class LaserPlaneError(StripelineError):
    """The light plane cannot be fitted, or fits too badly to be trusted; says why."""


@dataclass
class LaserView:
    name: str
    points: np.ndarray  # 3-D laser points on the board plane (camera frame, mm)
    line_rms_mm: float
    tilt_deg: float


def line_inliers(board_xy: np.ndarray, threshold: float, rng) -> np.ndarray:
    """RANSAC line on the board plane: the laser on a flat plate is straight there."""
    n = len(board_xy)
    picks = rng.integers(0, n, size=(200, 2))
    a, b = board_xy[picks[:, 0]], board_xy[picks[:, 1]]
    d = b - a
    length = np.linalg.norm(d, axis=1)
    ok = length > 1e-6
    normal = np.column_stack([-d[ok, 1], d[ok, 0]]) / length[ok, None]
    dist = np.abs((board_xy[None, :, :] - a[ok, None, :]) @ normal[:, :, None])[..., 0]
    best = int(np.argmax(np.sum(dist < threshold, axis=1)))
    inl = dist[best] < threshold
    for _ in range(2):
        c = board_xy[inl].mean(axis=0)
        _, _, vt = np.linalg.svd(board_xy[inl] - c, full_matrices=False)
        inl = np.abs((board_xy - c) @ vt[1]) < threshold
    return inl


def laser_points_on_board(on: np.ndarray, off: np.ndarray | None, board: Board, calib: Calibration, name: str,
                          *, pattern_model: bool = False, line_threshold_mm: float = 0.5,
                          rng=None) -> LaserView:
    """3-D points of the laser line on the plate of one pose (the board found in the laser-off image if given)."""
    rng = rng if rng is not None else np.random.default_rng(7)
    det = detect(off if off is not None else on, board, name)
    if not det.ok:
        raise PoseError(f"{name}: {det.reason}")
    pose = board_pose(det, calib, pattern_model=pattern_model)
    mask = np.zeros(on.shape[:2], np.uint8)
    # Only pixels inside the corners' hull are certainly on the board plane.
    cv2.fillConvexPoly(mask, cv2.convexHull(det.image_points.astype(np.int32)), 1)
    mask = cv2.erode(mask, np.ones((5, 5), np.uint8)).astype(bool)
    albedo = None
    if off is None and on.ndim == 2:
        albedo = board_albedo(board, pose.rotation, pose.translation, calib, on.shape)
    try:
        signal = laser_signal(on, off, albedo)
    except ValueError as exc:
        raise LaserPlaneError(f"{name}: {exc}") from None
    centres = line_centres(signal, mask)
    if len(centres) < MIN_LINE_POINTS:
        raise PoseError(f"{name}: laser line not found on the board ({len(centres)} points; need "
                        f"{MIN_LINE_POINTS}); the line must cross the board inside its corners")
    pts = intersect_plane(calib.rays(centres), pose.plane)
    board_xy = (pts - pose.translation) @ pose.rotation[:, :2]
    inl = line_inliers(board_xy, line_threshold_mm, rng)
    if inl.sum() < max(MIN_LINE_POINTS, len(inl) // 2):
        raise PoseError(f"{name}: the laser points on the board are not a straight line (only {inl.sum()} of "
                        f"{len(inl)} within {line_threshold_mm} mm of one); is something on the plate?")
    c = board_xy[inl].mean(axis=0)
    _, _, vt = np.linalg.svd(board_xy[inl] - c, full_matrices=False)
    line_rms = float(np.sqrt(np.mean(((board_xy[inl] - c) @ vt[1]) ** 2)))
    return LaserView(name, pts[inl], line_rms, pose.tilt_deg)


def calibrate_laser_plane(pairs, board: Board, calib: Calibration, *, max_rms_mm: float = 0.5,
                          inlier_mm: float = 0.5, pattern_model: bool = False, progress=None):
    """pairs: [(laser-on path, laser-off path or None)]. Returns (Plane, report dict)."""
    views, rejected = [], []
    for i, (on_path, off_path) in enumerate(pairs):
        name = Path(on_path).name
        if progress:
            progress(f"laser line in {name} ({i + 1}/{len(pairs)})")
        on = load_image(on_path)
        off = load_image(off_path) if off_path else None
        try:
            views.append(laser_points_on_board(on, off, board, calib, name, pattern_model=pattern_model))
        except PoseError as exc:
            rejected.append({"name": name, "reason": str(exc).split(": ", 1)[-1]})
    if len(views) < 2:
        why = "; ".join(f"{r['name']}: {r['reason']}" for r in rejected) or "none rejected"
        raise LaserPlaneError(f"only {len(views)} usable laser view(s), need 2 or more poses of the plate "
                              f"(rejected: {why})")
    points = np.vstack([v.points for v in views])
    if progress:
        progress(f"fitting the light plane to {len(points)} points from {len(views)} views")
    try:
        fit = fit_plane(points, threshold=inlier_mm, what="laser points")
    except PlaneFitError as exc:
        raise LaserPlaneError(str(exc)) from None
    plane = _canonical(fit.plane)
    report = {
        "residual_rms_mm": round(fit.residual_rms, 5),
        "residual_max_mm": round(fit.residual_max, 4),
        "points": int(fit.inliers.sum()),
        "points_rejected": int((~fit.inliers).sum()),
        "views_used": len(views), "views_rejected": len(rejected), "rejected": rejected,
        "per_view": [{"name": v.name, "points": len(v.points), "line_rms_mm": round(v.line_rms_mm, 4),
                      "tilt_deg": round(v.tilt_deg, 1)} for v in views],
        "normal": [float(v) for v in plane.normal], "d": plane.d,
        "angle_to_optical_axis_deg": round(math.degrees(math.asin(min(1.0, abs(plane.normal[2])))), 3),
        "max_rms_mm": max_rms_mm,
    }
    if fit.residual_rms > max_rms_mm:
        raise LaserPlaneError(
            f"the laser points fit a plane only to {fit.residual_rms:.3f} mm RMS (limit {max_rms_mm} mm): the "
            f"camera calibration, the board spec or a moved laser may be wrong; worst views: "
            + ", ".join(f"{v.name} (line {v.line_rms_mm:.3f} mm)" for v in sorted(views, key=lambda v: -v.line_rms_mm)[:3]))
    return plane, report


def _canonical(plane: Plane) -> Plane:
    """Sign convention: the normal's z component is negative (it points back towards the camera side)."""
    if plane.normal[2] > 0:
        return Plane(-plane.normal, -plane.d)
    return plane

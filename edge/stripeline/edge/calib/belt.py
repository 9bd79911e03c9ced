"""Belt calibration: the belt plane (height 0) from the plate lying on it, or from the laser on the bare belt."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..calibration import Calibration, Plane, intersect_plane
from ..errors import StripelineError
from .board import Board
from .detect import load_image
from .laser_line import laser_signal, line_centres
from .plane_fit import PlaneFitError, fit_plane
from .pose import poses_of_views


class BeltError(StripelineError):
    """The belt plane cannot be found from the given views; says why."""


def _towards_camera(normal: np.ndarray, d: float) -> Plane:
    """Orient so that the camera centre (origin) has positive height: n.0 - d > 0, i.e. d < 0."""
    return Plane(-normal, -d) if d > 0 else Plane(normal, d)


def belt_from_plate(images, board: Board, calib: Calibration, *, thickness_mm: float = 0.0,
                    pattern_model: bool = False, progress=None):
    """The plate's surface in every view, lowered by its thickness; one plane through all the corners."""
    points, per_view = [], []
    poses, rejected = poses_of_views(images, board, calib, pattern_model=pattern_model, progress=progress)
    for _, name, pose in poses:
        toward = _towards_camera(pose.plane.normal, pose.plane.d).normal
        points.append(pose.to_camera(pose.object_points) - thickness_mm * toward)
        per_view.append({"name": name, "tilt_deg": round(pose.tilt_deg, 1), "pose_rms_px": round(pose.rms_px, 4)})
    if not points:
        why = "; ".join(f"{r['name']}: {r['reason']}" for r in rejected)
        raise BeltError(f"no usable view of the plate on the belt (rejected: {why})")
    allp = np.vstack(points)
    try:
        # One view is already a plane (a grid of corners), so min_width only guards against a sliver.
        fit = fit_plane(allp, threshold=1.0, what="plate corners")
    except PlaneFitError as exc:
        raise BeltError(str(exc)) from None
    plane = _towards_camera(fit.plane.normal, fit.plane.d)
    report = {"method": "plate", "thickness_mm": thickness_mm, "views_used": len(points),
              "views_rejected": len(rejected), "rejected": rejected, "per_view": per_view,
              "residual_rms_mm": fit.residual_rms, "points": int(fit.inliers.sum()),
              "camera_height_mm": -plane.d, "normal": [float(v) for v in plane.normal], "d": plane.d}
    return plane, report


def belt_from_laser(images, calib: Calibration, *, offs=None, progress=None):
    """Laser on the bare belt: a 3-D line on the light plane; with the motion direction it spans the belt."""
    if calib.laser_plane is None or calib.motion_per_count is None:
        raise BeltError("the laser method needs 'laser_plane' and 'motion_per_count' in the calibration file; "
                        "run 'calibrate laser-plane' and 'calibrate motion' first, or use the plate method")
    offs = offs or [None] * len(images)
    pts = []
    for i, (path, off) in enumerate(zip(images, offs)):
        if progress:
            progress(f"laser line in {Path(path).name} ({i + 1}/{len(images)})")
        on = load_image(path)
        centres = line_centres(laser_signal(on, load_image(off) if off else None))
        pts.append(intersect_plane(calib.rays(centres), calib.laser_plane))
    line = np.vstack(pts)
    line = line[np.all(np.isfinite(line), axis=1)]
    if len(line) < 20:
        raise BeltError(f"laser line not found on the belt ({len(line)} points)")
    centre = line.mean(axis=0)
    _, s, vt = np.linalg.svd(line - centre, full_matrices=False)
    direction = vt[0]
    motion = calib.motion_per_count / np.linalg.norm(calib.motion_per_count)
    normal = np.cross(direction, motion)
    if np.linalg.norm(normal) < math.sin(math.radians(10)):
        raise BeltError("the laser line runs along the motion: the two do not span the belt plane")
    normal /= np.linalg.norm(normal)
    resid = (line - centre) @ normal
    plane = _towards_camera(normal, float(normal @ centre))
    report = {"method": "laser", "points": len(line), "residual_rms_mm": float(np.sqrt(np.mean(resid ** 2))),
              "line_length_mm": float(math.sqrt(12) * s[0] / math.sqrt(len(line))),  # uniform spread: L = sqrt(12) sigma
              "camera_height_mm": -plane.d, "normal": [float(v) for v in plane.normal], "d": plane.d}
    return plane, report

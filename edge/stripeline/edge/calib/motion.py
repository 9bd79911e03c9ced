"""Motion calibration: displacement per encoder count from board poses at two or more counts, with uncertainty."""

from __future__ import annotations

import math

import numpy as np

from ..calibration import Calibration
from ..errors import StripelineError
from .board import Board
from .pose import poses_of_views, rotation_angle_deg

MAX_ROTATION_DEG = 1.0  # the plate rides the belt: it translates, it should not turn


class MotionError(StripelineError):
    """Motion per count cannot be estimated from the given views; says why."""


def calibrate_motion(images, counts, board: Board, calib: Calibration, *, pattern_model: bool = False,
                     progress=None):
    """Motion per count (camera frame, mm/count) from the board at known encoder counts. Returns (vector, report)."""
    if len(images) != len(counts):
        raise MotionError(f"{len(images)} images but {len(counts)} counts: give one --counts value per image")
    if len(images) < 2:
        raise MotionError("need the plate at two or more encoder counts")
    counts = np.asarray(counts, dtype=np.float64)
    if np.ptp(counts) == 0:
        raise MotionError("all images have the same encoder count: move the belt between them")
    found, rejected = poses_of_views(images, board, calib, pattern_model=pattern_model, progress=progress)
    poses = [(counts[i], pose) for i, _, pose in found]
    if len(poses) < 2 or np.ptp([c for c, _ in poses]) == 0:
        why = "; ".join(f"{r['name']}: {r['reason']}" for r in rejected)
        raise MotionError(f"fewer than two usable views at different counts (rejected: {why})")
    # All views must show the same corners so that the board centre is the same physical point.
    common = set(map(tuple, poses[0][1].object_points.round(6)))
    for _, p in poses[1:]:
        common &= set(map(tuple, p.object_points.round(6)))
    if len(common) < 4:
        raise MotionError("the views share fewer than 4 board corners; keep the whole board in view")
    c = np.array([cnt for cnt, _ in poses])
    centres, covs = [], []
    keep = np.array(sorted(common))
    for _, p in poses:
        centres.append(p.to_camera(keep).mean(axis=0))
        covs.append(p.centre_cov)
    centres = np.array(centres)
    # Least-squares line centre(count) = c0 + m count: m is linear in the centres, m = sum a_i centre_i.
    a = (c - c.mean()) / np.sum((c - c.mean()) ** 2)
    motion = a @ centres
    cov = sum(ai * ai * cv for ai, cv in zip(a, covs))
    resid = centres - (centres.mean(axis=0) + np.outer(c - c.mean(), motion))
    if len(poses) > 2:
        # With more than two counts the scatter about the line is a second, model-free uncertainty.
        cov_resid = np.eye(3) * float(np.sum(resid ** 2)) / (3 * (len(poses) - 2)) * float(np.sum(a * a))
        cov = cov + cov_resid
    length = float(np.linalg.norm(motion))
    unit = motion / length
    sigma_pose = float(math.sqrt(max(unit @ cov @ unit, 0.0)))
    # The camera's focal-length uncertainty scales every pose distance, so it scales the motion too.
    f_rel = (calib.quality.get("camera") or {}).get("f_rel_sigma") or 0.0
    sigma_len = math.hypot(sigma_pose, f_rel * length)
    rotations = [rotation_angle_deg(poses[0][1].rotation, p.rotation) for _, p in poses[1:]]
    report = {
        "motion_per_count": [float(v) for v in motion],
        "mm_per_count": length,
        "mm_per_count_sigma": sigma_len,
        "relative_sigma": sigma_len / length,
        "sigma_from_poses": sigma_pose, "sigma_from_focal_length": f_rel * length,
        "vector_sigma": [float(math.sqrt(max(v, 0))) for v in np.diag(cov)],
        "views_used": len(poses), "views_rejected": len(rejected), "rejected": rejected,
        "counts": [float(v) for v in c],
        "max_rotation_deg": round(max(rotations), 4),
        "fit_residual_mm": float(np.sqrt(np.mean(np.sum(resid ** 2, axis=1)))),
        "warnings": [],
    }
    if max(rotations) > MAX_ROTATION_DEG:
        report["warnings"].append(f"the plate turned by {max(rotations):.2f} deg between views; it should only "
                                  f"translate with the belt (fix it to the belt)")
    return motion, report

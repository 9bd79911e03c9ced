"""Rig-to-belt calibration of the colour head: its camera frame tied to the laser head's map frame.

Two kinds of shot, both taken by the head itself (projector flash + camera, as in production):
- the bare belt (one or more shots): the one-shot cloud's plane is the belt, z = 0, its normal map z (up).
  This fixes the head's height and tilt; its RMS residual says how flat the belt and the decoding are.
- a target part (any part with a clear footprint, a box is best) shot at two or more places across the belt,
  each shot's CAPTURE count known, and the laser head's measured centroid of the same pass (its part
  message's centroid_mm).  The colour head's own centroid of each shot (measured by the same code on the
  levelled cloud) is met with the laser's by a 2-D rigid fit (Kabsch): the turn about the belt normal and
  the offset along and across the belt, which holds the encoder distance between the heads.  Its RMS
  residual (mm) is the calibration's figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..oneshot.procam import ProcamCalibration
from ..oneshot.single import decode_edges, find_edges, normalise
from ..oneshot.transitions import TransitionPattern
from .head import ColourError, ColourHead, ColourParams
from .rig import ColourRig, ColourRigError
from .triangulate import TablePlanes


@dataclass
class TargetShot:
    """One shot of the target: the image, its CAPTURE count, the laser head's centroid (map x, y mm) of it."""

    image: np.ndarray
    count: int
    laser_centroid_mm: tuple
    laser_max_height_mm: float | None = None
    name: str = ""


def shot_points(procam: ProcamCalibration, pattern: TransitionPattern, image: np.ndarray, *,
                planes: TablePlanes | None = None, max_residual_px: float = 0.05) -> np.ndarray:
    """Camera-frame points (N, 3) of one shot: decoded transition edges met with their projector columns."""
    planes = planes or TablePlanes(procam, pattern.edges - 0.5)
    norm, valid = normalise(image)
    edges = decode_edges(find_edges(norm, valid, local=True), pattern, image.shape[:2])
    dec = edges.index >= 0
    pts, res = planes.triangulate_edges(edges.row[dec], edges.x[dec], edges.index[dec])
    return pts[res <= max_residual_px]


def fit_belt(points: np.ndarray, *, rounds: int = 4) -> tuple[np.ndarray, float, float, int]:
    """Robust plane through camera-frame points: (unit normal towards the camera, d with n.X = d, RMS mm, inliers)."""
    pts = np.asarray(points, np.float64)
    keep = np.ones(len(pts), bool)
    n, d, rms = np.array([0.0, 0.0, -1.0]), 0.0, math.inf
    for _ in range(rounds + 1):
        if keep.sum() < 50:
            raise ColourRigError(f"the belt shots gave {int(keep.sum())} usable points (need 50 or more): is the "
                                 f"projector on and the belt in view?")
        c = pts[keep].mean(axis=0)
        _, _, vt = np.linalg.svd(pts[keep] - c, full_matrices=False)
        n = vt[2]
        if n @ c > 0:  # towards the camera (the origin): n.(0 - c) > 0
            n = -n
        d = float(n @ c)
        r = pts @ n - d
        sigma = 1.4826 * float(np.median(np.abs(r[keep])))
        new = np.abs(r) <= max(3.0 * sigma, 0.05)
        rms = float(np.sqrt(np.mean(r[keep] ** 2)))
        if np.array_equal(new, keep):
            break
        keep = new
    return n, d, rms, int(keep.sum())


def level_frame(normal: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): X_L = R X_cam + t, z up from the belt, x along the camera's x laid on the belt, origin below the camera."""
    z = np.asarray(normal, np.float64)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    foot = d * z  # the point of the belt nearest the camera centre (n.X = d; d < 0: the belt below)
    return R, -R @ foot


def kabsch_2d(p: np.ndarray, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Turn theta and shift s with q ~ Rot(theta) p + s (least squares); and the residuals (N,)."""
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    a, b = p - pc, q - qc
    theta = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    shift = qc - rot @ pc
    res = np.linalg.norm(p @ rot.T + shift - q, axis=1)
    return theta, shift, res


def calibrate_rig(procam: ProcamCalibration, pattern: TransitionPattern, belt_images: list, shots: list,
                  mm_per_count_y: float, *, pitch_mm: float = 0.25, max_residual_mm: float = 2.0) -> tuple[ColourRig, dict]:
    """The head's ColourRig from belt shots and target shots (TargetShot), with a report of the figures."""
    if not belt_images:
        raise ColourRigError("give at least one shot of the bare belt (the projector's pattern on the empty belt)")
    if len(shots) < 2:
        raise ColourRigError(f"give at least two target shots at different places across the belt (got {len(shots)}): "
                             f"one fixes the offset, the second the turn about the belt normal")
    planes = TablePlanes(procam, pattern.edges - 0.5)
    w, h = procam.camera.size
    for i, img in enumerate(list(belt_images) + [s.image for s in shots]):
        if not (isinstance(img, np.ndarray) and img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8):
            raise ColourRigError(f"image {i + 1}: need an 8-bit RGB image")
        if img.shape[:2] != (h, w):
            raise ColourRigError(f"image {i + 1} is {img.shape[1]}x{img.shape[0]} px, the head's camera {w}x{h}")
    belt = np.vstack([shot_points(procam, pattern, img, planes=planes) for img in belt_images])
    normal, d, belt_rms, belt_n = fit_belt(belt)
    R_l, t_l = level_frame(normal, d)
    # Each target shot measured in the levelled frame (no turn, no offset yet) by the head's own code.
    level = ColourRig(procam, R_l, t_l, mm_per_count_y)
    head = ColourHead(level, pattern, pitch_mm=pitch_mm, params=ColourParams(window_mm=160.0))
    colour_xy, laser_xy, per_shot = [], [], []
    for i, s in enumerate(shots):
        res = head.process(s.image, 0, part_y_mm=0.0)
        name = s.name or f"shot {i + 1}"
        if not res.ok:
            raise ColourRigError(f"{name}: the target was not measured ({res.message}); reshoot it in the head's view")
        cx, cy = res.measurements["centroid_mm"]
        colour_xy.append((cx, cy))
        # the laser's centroid is in the belt-fixed map: where that material was at the shot's count
        lx, ly = (float(v) for v in s.laser_centroid_mm)
        laser_xy.append((lx, ly - s.count * mm_per_count_y))
        per_shot.append({"shot": name, "count": int(s.count), "colour_centroid_level_mm": [round(cx, 3), round(cy, 3)],
                         "colour_max_height_mm": round(res.measurements["max_height_mm"], 3),
                         "laser_max_height_mm": s.laser_max_height_mm, "hit_rate": round(res.hit_rate, 3)})
    p, q = np.asarray(colour_xy), np.asarray(laser_xy)
    spread = float(np.max(np.linalg.norm(p - p.mean(axis=0), axis=1)))
    if spread < 10.0:
        raise ColourRigError(f"the target shots lie within {spread:.1f} mm of one another: place the target at least "
                             f"20 mm apart across the belt so the turn about the belt normal is defined")
    theta, shift, res = kabsch_2d(p, q)
    c, s_ = math.cos(theta), math.sin(theta)
    turn = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    rotation = turn @ R_l
    translation = turn @ t_l + np.array([shift[0], shift[1], 0.0])
    for entry, r in zip(per_shot, res):
        entry["residual_mm"] = round(float(r), 4)
        if entry["laser_max_height_mm"] is not None:
            entry["height_difference_mm"] = round(entry["colour_max_height_mm"] - float(entry["laser_max_height_mm"]), 3)
    residual = float(np.sqrt(np.mean(res ** 2)))
    tilt = math.degrees(math.acos(min(1.0, abs(float(normal @ np.array([0.0, 0.0, -1.0]))))))
    rig = ColourRig(procam, rotation, translation, mm_per_count_y)
    quality = {"belt_rms_mm": round(belt_rms, 4), "belt_points": belt_n, "residual_mm": round(residual, 4),
               "shots": len(shots), "camera_height_mm": round(rig.camera_height_mm, 3),
               "tilt_deg": round(tilt, 3), "turn_deg": round(math.degrees(theta), 4),
               "offset_counts": round(rig.offset_counts, 2)}
    rig.quality = quality
    report = {"step": "colour-rig", "ok": residual <= max_residual_mm, **quality, "per_shot": per_shot,
              "max_residual_mm": max_residual_mm}
    return rig, report

"""`calibrate check`: what a calibration file lacks and what in it is implausible, field by field."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..calibration import ALL_REQUIRED, CAMERA_FIELDS, Calibration
from ..errors import CalibrationError
from ..files import read_json

# Plausibility bounds for an inspection station camera; outside them a value is probably a mistake.
FOV_DEG = (3.0, 120.0)
ASPECT_TOLERANCE = 0.05
PRINCIPAL_POINT_FRACTION = 0.2  # of the image size, from the centre
TRIANGULATION_DEG = (10.0, 80.0)
LASER_MOTION_MIN_DEG = 20.0


def _item(level, field, message):
    return {"level": level, "field": field, "message": message}


def check_file(path) -> list[dict]:
    """Every finding about the file; level 'error' means the station cannot measure with it."""
    path = Path(path)
    try:
        raw = read_json(path, CalibrationError, "calibration file")
    except CalibrationError as exc:
        return [_item("error", "file", str(exc))]
    findings = []
    if isinstance(raw, dict):
        for name in ALL_REQUIRED:
            if raw.get(name) is None:
                step = {"laser_plane": "laser-plane", "belt_plane": "belt", "motion_per_count": "motion"}.get(name, "camera")
                findings.append(_item("error", name, f"missing; run 'stripeline calibrate {step}'"))
    if any(f["field"] in CAMERA_FIELDS for f in findings):
        return findings
    try:
        calib = Calibration.from_dict(raw, require=(), source=str(path))
    except CalibrationError as exc:  # the loader's message names the field and what to do
        return findings + [_item("error", "file", str(exc))]
    return findings + check_calibration(calib)


def check_calibration(calib: Calibration) -> list[dict]:
    out = []
    w, h = calib.image_size
    k = calib.camera_matrix
    fx, fy = k[0, 0], k[1, 1]
    fov = math.degrees(2 * math.atan(w / (2 * fx)))
    if not FOV_DEG[0] <= fov <= FOV_DEG[1]:
        out.append(_item("error", "camera_matrix", f"fx = {fx:.1f} px gives a {fov:.1f} deg horizontal field of view "
                                                   f"for a {w} px wide image (plausible {FOV_DEG[0]}-{FOV_DEG[1]} deg)"))
    else:
        out.append(_item("ok", "camera_matrix", f"fx = {fx:.1f} px, fy = {fy:.1f} px: {fov:.1f} deg field of view"))
    if abs(fy / fx - 1) > ASPECT_TOLERANCE:
        out.append(_item("warning", "camera_matrix", f"fy/fx = {fy / fx:.3f}: pixels this far from square are rare; "
                                                     f"check the calibration views"))
    dx, dy = k[0, 2] - w / 2, k[1, 2] - h / 2
    if abs(dx) > PRINCIPAL_POINT_FRACTION * w or abs(dy) > PRINCIPAL_POINT_FRACTION * h:
        out.append(_item("warning", "camera_matrix", f"principal point ({k[0, 2]:.1f}, {k[1, 2]:.1f}) is "
                                                     f"{math.hypot(dx, dy):.0f} px from the image centre"))
    corner = calib.undistort(np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]]))
    back = calib.distort(corner)
    if not np.all(np.isfinite(back)) or np.max(np.abs(back - [[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]])) > 0.5:
        out.append(_item("error", "dist_coeffs", "the distortion model does not invert at the image corners: the "
                                                 "coefficients are implausible for this image size"))
    rms = (calib.quality.get("camera") or {}).get("rms_px")
    if rms is not None and rms > 1.0:
        out.append(_item("warning", "quality.camera", f"camera reprojection RMS {rms:.2f} px is high (> 1 px)"))

    laser, belt, motion = calib.laser_plane, calib.belt_plane, calib.motion_per_count
    if laser is not None:
        tri = math.degrees(math.asin(min(1.0, abs(laser.normal[2]))))
        level = "ok" if TRIANGULATION_DEG[0] <= tri <= TRIANGULATION_DEG[1] else "warning"
        out.append(_item(level, "laser_plane", f"light sheet at {tri:.1f} deg to the optical axis (triangulation "
                                              f"angle; usual {TRIANGULATION_DEG[0]:.0f}-{TRIANGULATION_DEG[1]:.0f})"))
        centre_ray = calib.rays(np.array([[w / 2, h / 2]]))[0]
        hit = laser.d / (centre_ray @ laser.normal) if abs(centre_ray @ laser.normal) > 1e-9 else float("nan")
        if not hit > 0:
            out.append(_item("error", "laser_plane", "the light sheet does not cross the optical axis in front of the "
                                                     "camera: the sign of 'd' or the normal is wrong"))
    if belt is not None:
        tilt = math.degrees(math.acos(min(1.0, abs(belt.normal[2]))))
        out.append(_item("ok" if tilt < 60 else "warning", "belt_plane",
                         f"camera {-belt.d:.1f} mm above the belt, optical axis {tilt:.1f} deg from the belt normal"))
    if motion is not None:
        mm = float(np.linalg.norm(motion))
        along_axis = math.degrees(math.acos(min(1.0, abs(motion[2]) / mm)))
        footprint = calib.pixel_footprint_mm()
        per_pixel = f", {footprint / mm:.3g} counts per {footprint:.3g} mm pixel on the belt" if footprint else ""
        out.append(_item("ok", "motion_per_count", f"{mm * 1000:.3f} um per count{per_pixel}"))
        if along_axis < 30:
            out.append(_item("error", "motion_per_count", f"the motion is within {along_axis:.0f} deg of the optical "
                                                          f"axis: the belt would carry parts towards the camera"))
        if laser is not None:
            cross = math.degrees(math.asin(min(1.0, abs(float(motion @ laser.normal)) / mm)))
            if cross < LASER_MOTION_MIN_DEG:
                out.append(_item("error", "motion_per_count", f"the motion is only {cross:.0f} deg out of the light "
                                                              f"sheet: parts would slide along the laser line"))
    return out

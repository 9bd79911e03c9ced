"""Camera calibration: Zhang's method (cv2.calibrateCamera), HALCON's division model, per-view errors, coverage."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..calibration import Calibration
from ..errors import StripelineError
from .detect import Detection

MIN_VIEWS = 3
MAX_TILT_DEG = 75.0
COVERAGE_GRID = (8, 6)  # cells across, down


class CameraCalibrationError(StripelineError):
    """Too few usable views, or a fit that does not converge; says which views were rejected and why."""


@dataclass
class CameraResult:
    calibration: Calibration
    rms_px: float
    per_view: list[dict]  # {name, rms_px, corners, tilt_deg}
    rejected: list[dict]  # {name, reason}
    coverage: np.ndarray  # corners per cell, COVERAGE_GRID[1] x COVERAGE_GRID[0]
    rvecs: list[np.ndarray] = field(default_factory=list)
    tvecs: list[np.ndarray] = field(default_factory=list)
    brown_rms_px: float = float("nan")
    sigma_intrinsics: list[float] = field(default_factory=list)  # std of fx, fy, cx, cy (px)
    outliers: list[dict] = field(default_factory=list)  # views whose RMS is OUTLIER_RATIO x the others' median

    def report(self) -> dict:
        cal = self.calibration
        out = {
            "model": cal.distortion_model,
            "rms_px": round(self.rms_px, 5),
            "views_used": len(self.per_view),
            "views_rejected": len(self.rejected),
            "rejected": self.rejected,
            "per_view": self.per_view,
            "fx": cal.camera_matrix[0, 0], "fy": cal.camera_matrix[1, 1],
            "cx": cal.camera_matrix[0, 2], "cy": cal.camera_matrix[1, 2],
            "dist_coeffs": [float(v) for v in cal.dist_coeffs],
            "sigma_fx_fy_cx_cy": [round(v, 4) for v in self.sigma_intrinsics],
            # Relative focal-length uncertainty: every length the station measures scales with it.
            "f_rel_sigma": float(self.sigma_intrinsics[0] / cal.camera_matrix[0, 0]) if self.sigma_intrinsics else None,
            "coverage_fraction": round(float(np.mean(self.coverage > 0)), 3),
            "coverage_map": self.coverage.astype(int).tolist(),
            "outlier_views": self.outliers,
        }
        if cal.distortion_model == "division":
            out["division_kappa"] = cal.division_kappa
            out["brown_rms_px"] = round(self.brown_rms_px, 5)
        return out


def board_tilt_deg(rvec, tvec, centre_mm) -> float:
    """Angle between the board normal and the line of sight to the board centre."""
    rot, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))
    centre = rot @ np.asarray(centre_mm, dtype=np.float64) + np.asarray(tvec, dtype=np.float64).ravel()
    cos = abs(float(rot[:, 2] @ centre)) / float(np.linalg.norm(centre))
    return math.degrees(math.acos(min(1.0, cos)))


def coverage_map(points: list[np.ndarray], image_size, grid=COVERAGE_GRID) -> np.ndarray:
    w, h = image_size
    counts = np.zeros((grid[1], grid[0]), dtype=int)
    if points:
        allp = np.vstack(points)
        cx = np.clip((allp[:, 0] / w * grid[0]).astype(int), 0, grid[0] - 1)
        cy = np.clip((allp[:, 1] / h * grid[1]).astype(int), 0, grid[1] - 1)
        np.add.at(counts, (cy, cx), 1)
    return counts


def calibrate_camera(detections: list[Detection], model: str = "brown", *, fix_aspect: bool = False,
                     fix_k3: bool = False, max_tilt_deg: float = MAX_TILT_DEG, pattern_model: bool = False,
                     progress=None) -> CameraResult:
    """Intrinsics from the usable views; views too oblique for a stable pose are rejected with the angle."""
    if model not in ("brown", "division"):
        raise CameraCalibrationError(f"unknown distortion model {model!r}: use 'brown' or 'division'")
    rejected = [{"name": d.name, "reason": d.reason} for d in detections if not d.ok]
    views = [d for d in detections if d.ok]
    if not detections:
        raise CameraCalibrationError("no images given")
    image_size = detections[0].image_size
    flags = (cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0) | (cv2.CALIB_FIX_K3 if fix_k3 else 0)
    while True:
        _require_views(views, rejected)
        if progress:
            progress(f"calibrating ({model}) from {len(views)} views")
        obj = [d.object_points.astype(np.float32) for d in views]
        img = [d.image_points.astype(np.float32) for d in views]
        if pattern_model:
            img = _pattern_modelled(obj, img, image_size, flags, progress)
        k_init = np.eye(3)
        k_init[0, 0] = k_init[1, 1] = max(image_size)
        k_init[0, 2], k_init[1, 2] = (image_size[0] - 1) / 2, (image_size[1] - 1) / 2
        rms, k, dist, rvecs, tvecs, std_intr, _, _ = cv2.calibrateCameraExtended(
            obj, img, image_size, k_init if fix_aspect else None, None, flags=flags)
        # Standard deviations of fx, fy, cx, cy from the fit's covariance (corner noise only).
        sigma = [float(v) for v in np.ravel(std_intr)[:4]]
        if fix_aspect:  # OpenCV then fits fy alone and reports fx's deviation as 0
            sigma[0] = float(sigma[1] * k[0, 0] / k[1, 1])
        centre = [np.mean(d.object_points, axis=0) for d in views]
        tilts = [board_tilt_deg(r, t, c) for r, t, c in zip(rvecs, tvecs, centre)]
        too_oblique = [i for i, a in enumerate(tilts) if a > max_tilt_deg]
        if not too_oblique:
            break
        for i in too_oblique:
            rejected.append({"name": views[i].name, "reason": f"too oblique: board at {tilts[i]:.0f} deg to the line "
                                                              f"of sight (limit {max_tilt_deg:.0f}); tilt it less"})
        views = [v for i, v in enumerate(views) if i not in too_oblique]

    dist = dist.ravel()[:5]
    brown_rms = float(rms)
    if model == "division":
        if progress:
            progress("fitting the division model (kappa)")
        k, kappa, rvecs, tvecs, rms, sigma = fit_division(obj, img, k, dist, rvecs, tvecs, image_size,
                                                          fix_aspect=fix_aspect)
        data = {"image_size": list(image_size), "camera_matrix": k.tolist(), "dist_coeffs": [0.0] * 5,
                "distortion_model": "division", "division_kappa": kappa}
    else:
        data = {"image_size": list(image_size), "camera_matrix": k.tolist(), "dist_coeffs": dist.tolist()}
    calib = Calibration.from_dict(data, require=())
    # The later steps read the focal-length uncertainty from here (the CLI adds the rest of the report).
    calib.quality["camera"] = {"f_rel_sigma": float(sigma[0] / calib.camera_matrix[0, 0])}
    per_view = []
    for d, r, t, tilt in zip(views, rvecs, tvecs, tilts):
        rot, _ = cv2.Rodrigues(np.asarray(r, dtype=np.float64))
        proj = calib.project(d.object_points @ rot.T + np.asarray(t, dtype=np.float64).ravel())
        err = float(np.sqrt(np.mean(np.sum((proj - d.image_points) ** 2, axis=1))))
        per_view.append({"name": d.name, "rms_px": round(err, 4), "corners": int(len(d.image_points)),
                         "tilt_deg": round(tilt, 1)})
    # The RMS is always against the detected corners, also with --pattern-model.
    all_err = [v["rms_px"] ** 2 * v["corners"] for v in per_view]
    rms_detected = math.sqrt(sum(all_err) / sum(v["corners"] for v in per_view))
    return CameraResult(calib, rms_detected, per_view, rejected,
                        coverage_map([d.image_points for d in views], image_size),
                        [np.asarray(r).ravel() for r in rvecs], [np.asarray(t).ravel() for t in tvecs], brown_rms,
                        sigma, outlier_views(per_view))


OUTLIER_RATIO = 3.0   # a view this many times the others' median RMS was moved, blurred or mis-detected


def outlier_views(per_view: list[dict], ratio: float = OUTLIER_RATIO) -> list[dict]:
    """The views whose RMS is at least `ratio` x the median of the other views' (kept in the fit: the
    report names them so the operator can retake or drop them)."""
    out = []
    for i, v in enumerate(per_view):
        others = [w["rms_px"] for j, w in enumerate(per_view) if j != i]
        if len(others) < 2:
            continue
        median = float(np.median(others))
        if median > 0 and v["rms_px"] >= ratio * median:
            out.append({"name": v["name"], "rms_px": v["rms_px"], "median_rms_px": round(median, 4),
                        "times_median": round(v["rms_px"] / median, 1)})
    return out


def _require_views(views, rejected) -> None:
    if len(views) >= MIN_VIEWS:
        return
    why = "; ".join(f"{r['name']}: {r['reason']}" for r in rejected) or "none rejected"
    raise CameraCalibrationError(
        f"only {len(views)} usable view(s), need at least {MIN_VIEWS} (rejected: {why}); take more views of the "
        f"whole board at different tilts, covering the image")


def _pattern_modelled(obj, img, image_size, flags, progress):
    """Replace each view's corners by the pattern model fitted to them (paper 002), in undistorted coordinates.

    The model (a projective image of the designed board) holds exactly only for an ideal pinhole, so the
    corners are undistorted with a first calibration, modelled, and distorted back.
    """
    from .pattern_model import fit_homography, apply_homography

    if progress:
        progress("pattern modelling the corners (paper 002)")
    _, k, dist, _, _ = cv2.calibrateCamera(obj, img, image_size, None, None, flags=flags)
    calib = Calibration.from_dict({"image_size": list(image_size), "camera_matrix": k.tolist(),
                                   "dist_coeffs": dist.ravel()[:5].tolist()}, require=())
    out = []
    for o, i in zip(obj, img):
        design = o[:, :2].astype(np.float64)
        ideal = calib.undistort(i.astype(np.float64))
        h = fit_homography(design, ideal)
        out.append(calib.distort(apply_homography(h, design)).astype(np.float32))
    return out


def _rodrigues(rvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices (V, 3, 3) from rotation vectors (V, 3)."""
    theta = np.linalg.norm(rvecs, axis=1)
    safe = np.where(theta > 1e-12, theta, 1.0)
    kx, ky, kz = (rvecs / safe[:, None]).T
    zero = np.zeros_like(kx)
    kmat = np.stack([np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1), np.stack([-ky, kx, zero], -1)], -2)
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3) + s * kmat + (1 - c) * kmat @ kmat


def division_kappa_from_brown(k: np.ndarray, dist: np.ndarray, image_size) -> float:
    """Least-squares kappa matching a Brown model over the image (the start of the division fit)."""
    w, h = image_size
    u, v = np.meshgrid(np.linspace(0, w - 1, 24), np.linspace(0, h - 1, 18))
    pix = np.column_stack([u.ravel(), v.ravel()])
    ideal = cv2.undistortPointsIter(pix.reshape(-1, 1, 2), k, dist, None, None,
                                    (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)).reshape(-1, 2)
    distorted = np.column_stack([(pix[:, 0] - k[0, 2]) / k[0, 0], (pix[:, 1] - k[1, 2]) / k[1, 1]])
    # x_d / x_u = 1 + kappa r_d^2, linear in kappa.
    r2 = np.sum(distorted ** 2, axis=1)
    ratio = np.sqrt(np.sum(distorted ** 2, axis=1) / np.maximum(np.sum(ideal ** 2, axis=1), 1e-18))
    keep = r2 > 1e-6
    return float(np.sum((ratio[keep] - 1) * r2[keep]) / np.sum(r2[keep] ** 2))


def project_division(params_k, kappa, rot, t, obj) -> np.ndarray:
    fx, fy, cx, cy = params_k
    cam = obj @ np.swapaxes(rot, -1, -2) + t[:, None, :] if rot.ndim == 3 else obj @ rot.T + t
    x = cam[..., :2] / cam[..., 2:3]
    r2 = np.sum(x * x, axis=-1)
    scale = 2.0 / (1.0 + np.sqrt(np.clip(1.0 - 4.0 * kappa * r2, 1e-12, None)))
    xd = x * scale[..., None]
    return np.stack([fx * xd[..., 0] + cx, fy * xd[..., 1] + cy], axis=-1)


def fit_division(obj, img, k, dist, rvecs, tvecs, image_size, *, fix_aspect=False):
    """HALCON's one-parameter division model, fitted jointly with intrinsics and poses (scipy least_squares)."""
    n_views = len(obj)
    counts = [len(o) for o in obj]
    kappa0 = division_kappa_from_brown(k, dist, image_size)
    aspect = k[1, 1] / k[0, 0]
    n_intr = 4 if fix_aspect else 5
    start = [k[0, 0], k[0, 2], k[1, 2], kappa0] if fix_aspect else [k[0, 0], k[1, 1], k[0, 2], k[1, 2], kappa0]
    x0 = np.concatenate([start] + [np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in zip(rvecs, tvecs)])
    obj64 = [np.asarray(o, dtype=np.float64).reshape(-1, 3) for o in obj]
    img64 = [np.asarray(i, dtype=np.float64).reshape(-1, 2) for i in img]

    def unpack(x):
        if fix_aspect:
            fx, cx, cy, kappa = x[:4]
            intr = (fx, fx * aspect, cx, cy)
        else:
            fx, fy, cx, cy, kappa = x[:5]
            intr = (fx, fy, cx, cy)
        poses = x[n_intr:].reshape(n_views, 6)
        return intr, kappa, poses

    def residuals(x):
        intr, kappa, poses = unpack(x)
        rots = _rodrigues(poses[:, :3])
        out = [(project_division(intr, kappa, rots[v], poses[v, 3:], obj64[v]) - img64[v]).ravel()
               for v in range(n_views)]
        return np.concatenate(out)

    rows = np.repeat(np.arange(n_views), 2 * np.asarray(counts))  # view of each residual

    def jacobian(x):
        # Forward differences, but each pose parameter is stepped in all views at once (views do not
        # interact), so a dense Jacobian costs n_intr + 6 residual evaluations instead of n_intr + 6 V.
        base = residuals(x)
        jac = np.zeros((len(base), len(x)))
        for i in range(n_intr):
            step = 1e-7 * max(abs(x[i]), 1e-3)
            xp = x.copy()
            xp[i] += step
            jac[:, i] = (residuals(xp) - base) / step
        for j in range(6):
            cols = n_intr + 6 * np.arange(n_views) + j
            steps = 1e-7 * np.maximum(np.abs(x[cols]), 1e-3)
            xp = x.copy()
            xp[cols] += steps
            jac[np.arange(len(base)), cols[rows]] = (residuals(xp) - base) / steps[rows]
        return jac

    fit = least_squares(residuals, x0, jac=jacobian, method="lm", x_scale="jac", xtol=1e-10, ftol=1e-10,
                        max_nfev=100)
    # Stopping on the evaluation limit still leaves the best point found; only a failed start is fatal.
    if fit.status < 0 or not np.all(np.isfinite(fit.x)):
        raise CameraCalibrationError(f"the division-model fit did not converge ({fit.message}); try --model brown")
    intr, kappa, poses = unpack(fit.x)
    k_out = np.array([[intr[0], 0.0, intr[2]], [0.0, intr[1], intr[3]], [0.0, 0.0, 1.0]])
    rms = float(np.sqrt(np.mean(np.sum(fit.fun.reshape(-1, 2) ** 2, axis=1))))
    dof = max(len(fit.fun) - len(fit.x), 1)
    cov = float(fit.fun @ fit.fun) / dof * np.linalg.pinv(fit.jac.T @ fit.jac)
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    sigma = [std[0], std[0] * aspect, std[1], std[2]] if fix_aspect else list(std[:4])
    return k_out, float(kappa), [p[:3] for p in poses], [p[3:] for p in poses], rms, [float(v) for v in sigma]

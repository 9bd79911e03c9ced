"""The 27-parameter projector-camera calibration of paper 000 (section 3.3): dots on a panel at known heights, E1/E2/E3 minimised."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..errors import StripelineError

from .model import PARAM_NAMES, Device, Rig

DOTS_FORMAT = "stripeline-oneshot-dots/1"


class CalibrationFitError(StripelineError):
    """Calibration captures are unusable or the fit failed; the message names the view and camera."""


# --- dots in an image --------------------------------------------------------------------------------
def detect_dots(image: np.ndarray, min_area: int = 4, max_area: int | None = None) -> np.ndarray:
    """Sub-pixel centres (N, 2) of bright dots: intensity-weighted centroids above a local background."""
    g = image.max(axis=2) if image.ndim == 3 else image
    g = g.astype(np.float32)
    bg = cv2.morphologyEx(g, cv2.MORPH_OPEN, np.ones((31, 31), np.uint8))  # the panel without the dots
    fg = g - bg
    peak = float(np.percentile(fg, 99.95))
    if peak < 20:
        return np.zeros((0, 2))
    mask = (fg > 0.25 * peak).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = stats[:, cv2.CC_STAT_AREA]
    max_area = max_area or image.shape[0] * image.shape[1] // 500
    w = np.where(lab > 0, fg, 0).ravel().astype(np.float64)
    yy, xx = np.indices(lab.shape)
    sw = np.bincount(lab.ravel(), w, n)
    sx = np.bincount(lab.ravel(), w * (xx.ravel() + 0.5), n)  # pixel i spans [i, i+1)
    sy = np.bincount(lab.ravel(), w * (yy.ravel() + 0.5), n)
    keep = (np.arange(n) > 0) & (area >= min_area) & (area <= max_area) & (sw > 0)
    return np.stack([sx[keep] / sw[keep], sy[keep] / sw[keep]], axis=1)


def order_grid(pts: np.ndarray, cols: int, rows: int, where: str) -> np.ndarray:
    """Put detected dots in grid order (row-major, top-left first): (rows*cols, 2).

    The grid's four corners are the vertices of the dots' convex hull; the homography they define
    sends every dot to its (column, row), which must come out as a complete, one-to-one grid.
    """
    need = cols * rows
    if len(pts) != need:
        raise CalibrationFitError(f"{where}: found {len(pts)} dots, expected {cols}x{rows}={need}; "
                                  "check that the whole grid is in view and the panel is lit evenly")
    hull = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2)
    quad = None
    peri = cv2.arcLength(hull.reshape(-1, 1, 2), True)
    for eps in np.linspace(0.005, 0.1, 40):
        approx = cv2.approxPolyDP(hull.reshape(-1, 1, 2), eps * peri, True).reshape(-1, 2)
        if len(approx) == 4:
            quad = approx
            break
    if quad is None:
        raise CalibrationFitError(f"{where}: the dots do not form a four-cornered grid")
    s = quad.sum(axis=1)
    d = quad[:, 0] - quad[:, 1]
    tl, br = quad[np.argmin(s)], quad[np.argmax(s)]
    tr, bl = quad[np.argmax(d)], quad[np.argmin(d)]
    H = cv2.getPerspectiveTransform(np.float32([tl, tr, br, bl]),
                                    np.float32([[0, 0], [cols - 1, 0], [cols - 1, rows - 1], [0, rows - 1]]))
    g = cv2.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float32), H).reshape(-1, 2)
    gi = np.rint(g).astype(int)
    if np.abs(g - gi).max() > 0.3 or gi.min() < 0 or gi[:, 0].max() >= cols or gi[:, 1].max() >= rows:
        raise CalibrationFitError(f"{where}: the dots do not sit on a regular {cols}x{rows} grid")
    idx = gi[:, 1] * cols + gi[:, 0]
    if len(np.unique(idx)) != need:
        raise CalibrationFitError(f"{where}: two dots fall on one grid position")
    out = np.empty((need, 2))
    out[idx] = pts
    return out


@dataclass
class DotObservations:
    """Eq. (10): for every dot and panel height, Z, the projector pixel, and both camera pixels."""

    z: np.ndarray  # (N,)
    proj: np.ndarray  # (N, 2)
    cam1: np.ndarray  # (N, 2)
    cam2: np.ndarray  # (N, 2)
    cam_size: tuple  # (width, height) of the camera images

    def __len__(self):
        return len(self.z)


def load_captures(manifest_path) -> DotObservations:
    """Read a dots manifest (see docs/oneshot.md), find and order the dots in every image."""
    mp = Path(manifest_path)
    try:
        man = json.loads(mp.read_text())
    except FileNotFoundError:
        raise CalibrationFitError(f"{mp}: manifest not found") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise CalibrationFitError(f"{mp}: not a readable JSON manifest ({exc})") from None
    if man.get("format") != DOTS_FORMAT:
        raise CalibrationFitError(f"{mp}: format must be {DOTS_FORMAT!r}")
    try:
        cols, rows = int(man["grid"]["cols"]), int(man["grid"]["rows"])
        grid = np.asarray(man["grid"]["points"], float).reshape(rows * cols, 2)
        views = man["views"]
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationFitError(f"{mp}: needs grid.cols, grid.rows, grid.points and views ({exc})") from None
    zs, p, c1, c2 = [], [], [], []
    size = None
    for k, v in enumerate(views):
        got = []
        for cam in ("cam1", "cam2"):
            f = mp.parent / str(v.get(cam, ""))
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                raise CalibrationFitError(f"{mp}: view {k} {cam}: cannot read image {f}")
            size = size or (img.shape[1], img.shape[0])
            got.append(order_grid(detect_dots(img), cols, rows, f"view {k} (z={v.get('z')}) {cam} {f.name}"))
        zs.append(np.full(len(grid), float(v["z"])))
        p.append(grid)
        c1.append(got[0])
        c2.append(got[1])
    if len(views) < 3:
        raise CalibrationFitError(f"{mp}: {len(views)} views; the fit needs the panel at three or more heights")
    return DotObservations(np.concatenate(zs), np.concatenate(p), np.concatenate(c1), np.concatenate(c2), size)


# --- the fit -------------------------------------------------------------------------------------------
def _projector_from(dev: Device, v) -> Device:
    """Projector from its free parameters: the gauge puts its centre pixel's ray through the origin."""
    z, psi, phi, k1, k2, f = v
    trial = dev.with_params([0, 0, z, psi, phi, dev.theta, k1, k2, f])
    axis = trial.R[:, 2]
    s = z / axis[2]
    return trial.with_params([s * axis[0], s * axis[1], z, psi, phi, dev.theta, k1, k2, f])


def _unpack(rig: Rig, v, tilt: bool):
    proj = _projector_from(rig.projector, v[0:6])
    c1 = rig.cam1.with_params(v[6:15])
    c2 = rig.cam2.with_params(v[15:24])
    ab = v[24:26] if tilt else (0.0, 0.0)
    return proj, c1, c2, ab


def _on_plane(dev: Device, px, z, ab):
    """Points where the rays of pixels px (N, 2) meet the panel z = Z + a x + b y."""
    d = dev.rays(px[:, 0], px[:, 1])
    n = np.array([-ab[0], -ab[1], 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z - dev.centre @ n) / (d @ n)
    t = np.where(t > 0, t, np.nan)  # the panel behind the device: this guess cannot be right
    return dev.centre + t[:, None] * d


def three_estimates(proj, c1, c2, obs: DotObservations, ab=(0.0, 0.0)):
    """The projected point and the two monitored points of every dot (paper fig. 3b)."""
    return (_on_plane(proj, obs.proj, obs.z, ab), _on_plane(c1, obs.cam1, obs.z, ab),
            _on_plane(c2, obs.cam2, obs.z, ab))


def errors(rig: Rig, obs: DotObservations, ab=(0.0, 0.0)):
    """E1, E2, E3 of eq. (11) for every dot (mm)."""
    c1, c2 = rig.cam1.with_size(*obs.cam_size), rig.cam2.with_size(*obs.cam_size)
    xp, x1, x2 = three_estimates(rig.projector, c1, c2, obs, ab)
    return (np.linalg.norm(xp - x1, axis=1), np.linalg.norm(xp - x2, axis=1), np.linalg.norm(x1 - x2, axis=1))


_FLIP = np.diag([-1.0, 1.0, -1.0])  # device frame (looks along -z, picture turned) -> OpenCV camera frame


def angles_of(R: np.ndarray) -> tuple[float, float, float]:
    """(psi, phi, theta) with R = Rz(theta) Rx(psi) Ry(phi), eq. (6)."""
    psi = float(np.arcsin(np.clip(R[2, 1], -1, 1)))
    phi = float(np.arctan2(-R[2, 0], R[2, 2]))
    theta = float(np.arctan2(-R[0, 1], R[1, 1]))
    return psi, phi, theta


def opencv_camera_guess(cam: Device, projector: Device, obs: DotObservations, which: str) -> Device:
    """A camera's nine parameters from OpenCV's own calibration of it (the issue's better initial guess).

    The dots' 3-D positions come from the projector of the rig description met with the known panel
    heights; `cv2.calibrateCamera` (non-planar target, so it starts from the description's focal length)
    fits K, k1, k2 and the pose, which convert to the paper's model: f from fx and the pixel size,
    centre and eq. (6) angles from the pose, and the distortion series inverted to first order.
    """
    cam = cam.with_size(*obs.cam_size)
    X = _on_plane(projector, obs.proj, obs.z, (0.0, 0.0))
    px = obs.cam1 if which == "cam1" else obs.cam2
    pw, ph = cam.pixel_mm
    K0 = np.array([[cam.f / pw, 0, cam.h_pixels / 2 - 0.5], [0, cam.f / ph, cam.v_pixels / 2 - 0.5], [0, 0, 1]])
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_ZERO_TANGENT_DIST
             | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_ASPECT_RATIO)
    ok = np.isfinite(X).all(axis=1)
    rms, K, dist, rv, tv = cv2.calibrateCamera([X[ok].astype(np.float32)], [(px[ok] - 0.5).astype(np.float32)],
                                               (cam.h_pixels, cam.v_pixels), K0, np.zeros(5), flags=flags)
    Rcv, _ = cv2.Rodrigues(rv[0])
    R = Rcv.T @ _FLIP
    C = (-Rcv.T @ tv[0]).ravel()
    f = float((K[0, 0] * pw + K[1, 1] * ph) / 2)
    k1cv, k2cv = float(dist.ravel()[0]), float(dist.ravel()[1])
    psi, phi, theta = angles_of(R)
    return cam.with_params([C[0], C[1], C[2], psi, phi, theta, -k1cv / f**2, (3 * k1cv**2 - k2cv) / f**4, f])


def opencv_guess(initial: Rig, obs: DotObservations) -> Rig:
    """The rig description's projector with both cameras as OpenCV calibrates them."""
    p = initial.projector
    return Rig(p, opencv_camera_guess(initial.cam1, p, obs, "cam1").with_size(initial.cam1.h_pixels, initial.cam1.v_pixels),
               opencv_camera_guess(initial.cam2, p, obs, "cam2").with_size(initial.cam2.h_pixels, initial.cam2.v_pixels))


def calibrate(initial: Rig, obs: DotObservations, fit_tilt: bool = False, init: str = "rig") -> Rig:
    """Least-squares estimate of the 27 parameters, minimising E1, E2, E3 over every dot.

    World frame as in the paper: the origin is where the projector's centre pixel meets the panel at
    Z = 0; the projector's roll (theta) is held at its initial value, which fixes the turn about z that
    flat panels cannot see, and x_p, y_p follow from the origin.  So 24 parameters are free (26 with
    the panel tilt), and 27 are reported, with one-sigma uncertainties from the Jacobian.
    """
    if init == "opencv":
        initial = opencv_guess(initial, obs)
    elif init != "rig":
        raise CalibrationFitError(f"initial guess must be 'rig' or 'opencv', not {init!r}")
    w, h = obs.cam_size
    base = Rig(initial.projector, initial.cam1.with_size(w, h), initial.cam2.with_size(w, h))
    p0 = base.projector
    v0 = np.concatenate([[p0.z, p0.psi, p0.phi, p0.k1, p0.k2, p0.f], base.cam1.params, base.cam2.params,
                         [0.0, 0.0] if fit_tilt else []])

    def resid(v):
        proj, c1, c2, ab = _unpack(base, v, fit_tilt)
        xp, x1, x2 = three_estimates(proj, c1, c2, obs, ab)
        r = np.concatenate([(xp - x1).ravel(), (xp - x2).ravel(), (x1 - x2).ravel()])
        return np.nan_to_num(r, nan=1e3)

    r0 = resid(v0)
    if not np.all(np.isfinite(r0)) or np.median(np.abs(r0)) > 200:
        raise CalibrationFitError("the initial rig is too far from the captures (median error "
                                  f"{np.median(np.abs(r0)):.0f} mm): give a closer rig description")
    # Distortion coefficients are tiny numbers: scale them so every parameter moves on a like scale.
    scale = np.ones_like(v0)
    for off in (3, 6 + 6, 15 + 6):
        scale[off:off + 2] = [1e-4, 1e-6]
    for off in (6, 15):
        scale[off + 3:off + 6] = 1e-2
    scale[1:3] = 1e-2
    sol = least_squares(resid, v0, x_scale=scale, method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                        max_nfev=2000)
    if not sol.success and sol.status <= 0:
        raise CalibrationFitError(f"the fit did not converge ({sol.message})")
    proj, c1, c2, ab = _unpack(base, sol.x, fit_tilt)
    rig = Rig(proj, c1.with_size(initial.cam1.h_pixels, initial.cam1.v_pixels),
              c2.with_size(initial.cam2.h_pixels, initial.cam2.v_pixels))
    # Uncertainties: covariance (J^T J)^-1 s^2, then to the 27 reported parameters (x_p, y_p derived).
    J = sol.jac
    dof = max(1, len(sol.fun) - len(sol.x))
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        cov = np.linalg.pinv(J.T @ J) * s2
    except np.linalg.LinAlgError:
        cov = np.full((len(sol.x), len(sol.x)), np.nan)
    full = lambda v: Rig(*_unpack(base, v, fit_tilt)[:3]).params  # noqa: E731
    D = np.empty((27, len(sol.x)))
    f0 = full(sol.x)
    for i in range(len(sol.x)):
        dv = np.zeros_like(sol.x)
        dv[i] = 1e-6 * max(1.0, abs(sol.x[i])) if scale[i] == 1 else scale[i] * 1e-4
        D[:, i] = (full(sol.x + dv) - f0) / dv[i]
    sigma = np.sqrt(np.maximum(np.diag(D @ cov @ D.T), 0))
    e1, e2, e3 = errors(rig, obs, ab)
    names = [f"{n}_{d}" for d in ("p", "c1", "c2") for n in PARAM_NAMES]
    report = {
        "dots": int(len(obs)), "views": int(len(np.unique(obs.z))),
        "E1_mean_mm": float(e1.mean()), "E2_mean_mm": float(e2.mean()), "E3_mean_mm": float(e3.mean()),
        "E_max_mm": float(max(e1.max(), e2.max(), e3.max())),
        "parameters": {n: {"value": float(v), "sigma": float(s)} for n, v, s in zip(names, rig.params, sigma)},
        "held": {"theta_p": "gauge (turn about z)", "x_p, y_p": "from the origin convention"},
        "iterations": int(sol.nfev),
        "initial_guess": init,
        "initial_E_mean_mm": float(np.mean([e.mean() for e in errors(initial, obs)])),
    }
    if fit_tilt:
        report["panel_tilt"] = {"dz_dx": float(ab[0]), "dz_dy": float(ab[1])}
    return Rig(rig.projector, rig.cam1, rig.cam2, report)

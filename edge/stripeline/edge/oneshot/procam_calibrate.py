"""Calibrating a projector-camera pair: a printed board for the camera, a projected board for the projector.

Per pose two captures: the printed board under room light (projector dark), and the projector's
chessboard on the blank part of the same panel (room light dim).  The camera comes from
`cv2.calibrateCamera` on the printed boards; each projected corner's camera ray meets that pose's board
plane, which gives the projector's corners in board coordinates, so the projector calibrates as an inverse
camera; `cv2.stereoCalibrate` (intrinsics fixed) then gives R, T.  Views that fail are kept out with the
reason, and views whose reprojection error stands out are dropped and the fit repeated.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from ..calib.board import Board
from ..calib.detect import detect
from ..calib.board import PROJECTED_HELP
from ..errors import StripelineError
from .procam import Device, ProcamCalibration


class ProcamCalibrationError(StripelineError):
    """Too few usable views, or a spec that cannot be used; the message says what to do."""


@dataclass(frozen=True)
class ProjectedBoard:
    """A chessboard drawn in the projector image: (cols+1) x (rows+1) squares of `square` px from `origin`."""

    cols: int
    rows: int
    square: int
    origin: tuple[int, int]

    @classmethod
    def parse(cls, spec: str) -> "ProjectedBoard":
        m = re.fullmatch(r"(\d+)x(\d+):(\d+)(?::(\d+),(\d+))?", spec.strip())
        if not m:
            raise ProcamCalibrationError(f"projected board {spec!r}: expected {PROJECTED_HELP}")
        cols, rows, sq = (int(g) for g in m.groups()[:3])
        x0, y0 = (int(m.group(4)), int(m.group(5))) if m.group(4) else (0, 0)
        if cols < 3 or rows < 3 or sq < 8:
            raise ProcamCalibrationError(f"projected board {spec!r}: needs at least 3x3 inner corners and 8 px squares")
        return cls(cols, rows, sq, (x0, y0))

    def corners(self) -> np.ndarray:
        """Inner corners in OpenCV projector pixels, row by row (as findChessboardCorners reports them)."""
        i, j = np.meshgrid(np.arange(1, self.cols + 1), np.arange(1, self.rows + 1))
        # A corner lies on the boundary between pixels: OpenCV's pixel centres are at integers.
        return np.column_stack([self.origin[0] + i.ravel() * self.square - 0.5,
                                self.origin[1] + j.ravel() * self.square - 0.5]).astype(np.float64)

    def image(self, size) -> np.ndarray:
        """The projector image: the board with a white margin of half a square, dark elsewhere (RGB)."""
        w, h = size
        ox, oy = self.origin
        x1, y1 = ox + (self.cols + 1) * self.square, oy + (self.rows + 1) * self.square
        m = self.square // 2
        if ox - m < 0 or oy - m < 0 or x1 + m > w or y1 + m > h:
            raise ProcamCalibrationError(f"projected board runs past the {w}x{h} projector image")
        img = np.zeros((h, w, 3), np.uint8)
        img[oy - m:y1 + m, ox - m:x1 + m] = 255
        for j in range(self.rows + 1):
            for i in range(self.cols + 1):
                if (i + j) % 2 == 0:
                    img[oy + j * self.square:oy + (j + 1) * self.square, ox + i * self.square:ox + (i + 1) * self.square] = 0
        return img


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean(np.sum((np.asarray(a) - np.asarray(b)) ** 2, axis=-1))))


def _orient(points: np.ndarray, cols: int, rows: int):
    """Corners ordered as the projector drew them (camera and projector both upright): flip a 180-degree
    reading; None for a mirrored one."""
    p = points.reshape(rows, cols, 2)
    along = p[0, -1] - p[0, 0]
    down = p[-1, 0] - p[0, 0]
    if along[0] > 0 and down[1] > 0:
        return points
    if along[0] < 0 and down[1] < 0:
        return points[::-1].copy()
    return None


def _mask_print(image: np.ndarray, printed_pts: np.ndarray, square_px: float) -> np.ndarray:
    """The projected capture with the printed board's area greyed out, so only the projected board is found."""
    out = image.copy()
    hull = cv2.convexHull(printed_pts.astype(np.float32))
    c = hull.reshape(-1, 2).mean(axis=0)
    grown = c + (hull.reshape(-1, 2) - c) * 1.0 + np.sign(hull.reshape(-1, 2) - c) * 1.5 * square_px
    fill = [int(v) for v in np.median(image.reshape(-1, image.shape[-1] if image.ndim == 3 else 1), axis=0)]
    cv2.fillConvexPoly(out, grown.astype(np.int32), fill if image.ndim == 3 else fill[0])
    return out


def _find_projected(image: np.ndarray, projected: ProjectedBoard):
    """Sub-pixel corners of the projected board, or why not.  The refinement window scales with the squares
    as seen (a projected board's squares may be small in the camera, and a fixed window would reach the
    board's margin)."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(grey, (projected.cols, projected.rows), flags=flags)
    if not ok:
        return (f"no complete {projected.cols}x{projected.rows} inner-corner board in view (the projected board must "
                f"land whole on the blank part of the panel)")
    p = corners.reshape(projected.rows, projected.cols, 2)
    side = float(np.median(np.linalg.norm(np.diff(p, axis=1), axis=2)))
    win = int(max(2, min(11, round(0.35 * side))))
    corners = cv2.cornerSubPix(grey, corners, (win, win), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.005))
    return corners.reshape(-1, 2).astype(np.float64)


def calibrate_procam(views, board: Board, projected: ProjectedBoard, projector_size, *, fix_k3: bool = True,
                     projector_k1_only: bool = True, max_view_rms: float = 1.0, min_views: int = 4, progress=None) -> tuple[ProcamCalibration, dict]:
    """`views`: [(name, printed image, projected image[, board origin])], images as stored (BGR or grey
    uint8); a view's origin (x0, y0) moves the projected board there (default: `projected`'s).

    Returns the calibration and a report: RMS of each fit, per-view RMS, rejected views with reasons.
    """
    if board.kind != "chessboard":
        raise ProcamCalibrationError("the printed board must be a chessboard (chessboard:COLSxROWS:SQUARE_MM)")
    pw, ph = projector_size
    rejected, usable = [], []
    size = None
    for view in views:
        name, printed, proj_img = view[:3]
        here = ProjectedBoard(projected.cols, projected.rows, projected.square,
                              tuple(view[3]) if len(view) > 3 and view[3] is not None else projected.origin)
        corners_px = here.corners()
        if corners_px.min() < 0 or corners_px[:, 0].max() >= pw or corners_px[:, 1].max() >= ph:
            raise ProcamCalibrationError(f"{name}: the projected board at {here.origin} runs past the {pw}x{ph} projector")
        if printed.shape[:2] != proj_img.shape[:2]:
            rejected.append({"name": name, "reason": "printed and projected captures differ in size"})
            continue
        if size is None:
            size = (printed.shape[1], printed.shape[0])
        elif (printed.shape[1], printed.shape[0]) != size:
            raise ProcamCalibrationError(f"{name}: image is {printed.shape[1]}x{printed.shape[0]}, the first "
                                         f"{size[0]}x{size[1]}: one camera, one resolution")
        if progress:
            progress(f"detecting boards in {name}")
        det = detect(printed, board, name)
        if not det.ok:
            rejected.append({"name": name, "reason": f"printed board: {det.reason}"})
            continue
        sq_px = float(np.median(np.linalg.norm(np.diff(det.image_points.reshape(board.rows, board.cols, 2),
                                                       axis=1), axis=2)))
        found = _find_projected(_mask_print(proj_img, det.image_points, sq_px), projected)
        if isinstance(found, str):
            rejected.append({"name": name, "reason": f"projected board: {found}"})
            continue
        pts = _orient(found, projected.cols, projected.rows)
        if pts is None:
            rejected.append({"name": name, "reason": "projected board seen mirrored: camera and projector must "
                                                     "both be upright (not through a mirror)"})
            continue
        usable.append({"name": name, "obj": det.object_points.astype(np.float32),
                       "img": det.image_points.astype(np.float32), "proj_cam": pts.astype(np.float32),
                       "proj_px": corners_px.astype(np.float32), "origin": here.origin})
    if len(usable) < min_views:
        raise ProcamCalibrationError(f"only {len(usable)} usable views (need {min_views}): "
                                     + "; ".join(f"{r['name']}: {r['reason']}" for r in rejected))
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)

    def camera_fit(vs):
        rms, K, dist, rv, tv = cv2.calibrateCamera([v["obj"] for v in vs], [v["img"] for v in vs], size, None, None,
                                                   flags=flags, criteria=crit)
        per = [_rms(cv2.projectPoints(v["obj"], r, t, K, dist)[0].reshape(-1, 2), v["img"]) for v, r, t in zip(vs, rv, tv)]
        return rms, K, dist, rv, tv, per

    rms_c, Kc, dc, rvecs, tvecs, per_c = camera_fit(usable)
    # Views whose error stands out (a misdetection, motion blur) are dropped and the camera refitted.
    limit = max(max_view_rms, 3 * float(np.median(per_c)))
    bad = [i for i, e in enumerate(per_c) if e > limit]
    if bad and len(usable) - len(bad) >= min_views:
        for i in bad:
            rejected.append({"name": usable[i]["name"], "reason": f"camera reprojection RMS {per_c[i]:.3f} px "
                                                                  f"over {limit:.3f} px"})
        usable = [v for i, v in enumerate(usable) if i not in bad]
        rms_c, Kc, dc, rvecs, tvecs, per_c = camera_fit(usable)
    # Each projected corner: its camera ray met with the pose's board plane, in board coordinates (z = 0).
    obj_p = []
    for v, rv, tv in zip(usable, rvecs, tvecs):
        Rb = cv2.Rodrigues(rv)[0]
        und = cv2.undistortPointsIter(v["proj_cam"].reshape(-1, 1, 2).astype(np.float64), Kc, dc, None, None,
                                      crit).reshape(-1, 2)
        d = np.column_stack([und, np.ones(len(und))])
        n, t0 = Rb[:, 2], tv.ravel()
        s = (n @ t0) / (d @ n)
        X = s[:, None] * d
        Xb = (X - t0) @ Rb
        Xb[:, 2] = 0.0
        obj_p.append(Xb.astype(np.float32))
    img_p = [v["proj_px"] for v in usable]
    # One projected board covers a small part of the projector's image: its lens is fitted with k1 alone
    # unless asked otherwise (k2 and the tangential terms are not determined from one small region).
    pflags = flags | (cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST if projector_k1_only else 0)
    rms_p, Kp, dp, rvp, tvp = cv2.calibrateCamera(obj_p, img_p, (pw, ph), None, None, flags=pflags, criteria=crit)
    per_p = [_rms(cv2.projectPoints(o, r, t, Kp, dp)[0].reshape(-1, 2), q) for o, q, r, t in zip(obj_p, img_p, rvp, tvp)]
    rms_s, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(obj_p, [v["proj_cam"] for v in usable], img_p, Kc, dc, Kp, dp,
                                                        size, flags=cv2.CALIB_FIX_INTRINSIC, criteria=crit)
    cal = ProcamCalibration(Device(Kc, dc.ravel(), size), Device(Kp, dp.ravel(), (pw, ph)), R, T.ravel())
    report = {"camera_rms_px": float(rms_c), "projector_rms_px": float(rms_p), "stereo_rms_px": float(rms_s),
              "views_used": len(usable), "views_rejected": len(rejected),
              "per_view": [{"name": v["name"], "camera_rms_px": round(a, 4), "projector_rms_px": round(b, 4),
                            "projected_origin": list(v["origin"])}
                           for v, a, b in zip(usable, per_c, per_p)],
              "rejected": rejected, "baseline_mm": float(np.linalg.norm(T)),
              "board": board.spec, "projected_board": f"{projected.cols}x{projected.rows}:{projected.square}"}
    cal.report = report
    return cal, report

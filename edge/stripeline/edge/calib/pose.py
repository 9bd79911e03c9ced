"""Board pose from detected corners with a calibrated camera (any distortion model), with its uncertainty."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..calibration import Calibration, Plane
from ..errors import StripelineError
from .camera import board_tilt_deg
from .detect import Detection, detect, load_image


class PoseError(StripelineError):
    """The board pose of a view cannot be found reliably."""


@dataclass
class BoardPose:
    name: str
    rotation: np.ndarray  # board -> camera
    translation: np.ndarray
    rms_px: float  # reprojection error against the detected corners
    tilt_deg: float
    centre: np.ndarray  # board centre (mean of the corners used) in camera coordinates
    centre_cov: np.ndarray  # its 3x3 covariance (mm^2) from the corner residuals
    object_points: np.ndarray  # the corners used, board frame

    @property
    def plane(self) -> Plane:
        normal = self.rotation[:, 2]
        return Plane.from_normal_d(normal, float(normal @ self.translation))

    def to_camera(self, board_points: np.ndarray) -> np.ndarray:
        return board_points @ self.rotation.T + self.translation


def board_pose(det: Detection, calib: Calibration, max_tilt_deg: float = 75.0, pattern_model: bool = False) -> BoardPose:
    """solvePnP on undistorted (normalised) corners, so the division model is honoured as well as Brown.

    With `pattern_model` the undistorted corners are first replaced by their pattern model (paper 002).
    """
    if not det.ok:
        raise PoseError(f"{det.name}: {det.reason}")
    norm = calib.undistort(det.image_points)
    obj = det.object_points
    if pattern_model:
        from .pattern_model import model_points

        norm = model_points(obj[:, :2], norm)
    eye = np.eye(3)
    ok, rvec, tvec = cv2.solvePnP(obj, norm, eye, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise PoseError(f"{det.name}: no board pose fits the corners; check the board spec and the camera file")
    rvec, tvec = cv2.solvePnPRefineLM(obj, norm, eye, None, rvec, tvec)
    proj, jac = cv2.projectPoints(obj, rvec, tvec, eye, None)
    resid = (proj.reshape(-1, 2) - norm).ravel()
    f = 0.5 * (calib.camera_matrix[0, 0] + calib.camera_matrix[1, 1])
    rms_px = float(np.sqrt(np.mean(resid.reshape(-1, 2) ** 2 * 2))) * f
    j = jac[:, :6]
    dof = max(len(resid) - 6, 1)
    sigma2 = float(resid @ resid) / dof
    cov_pose = sigma2 * np.linalg.pinv(j.T @ j)
    centre_b = obj.mean(axis=0)
    rot, _ = cv2.Rodrigues(rvec)
    centre = rot @ centre_b + tvec.ravel()
    # d(centre)/d(pose) by finite differences: Rodrigues' derivative is awkward in closed form.
    g = np.zeros((3, 6))
    for i in range(3):
        dr = np.zeros(3)
        dr[i] = 1e-6
        rot_i, _ = cv2.Rodrigues(rvec.ravel() + dr)
        g[:, i] = (rot_i @ centre_b - rot @ centre_b) / 1e-6
    g[:, 3:] = np.eye(3)
    tilt = board_tilt_deg(rvec, tvec, centre_b)
    pose = BoardPose(det.name, rot, tvec.ravel(), rms_px, tilt, centre, g @ cov_pose @ g.T, obj)
    if tilt > max_tilt_deg:
        raise PoseError(f"{det.name}: too oblique: board at {tilt:.0f} deg to the line of sight (limit "
                        f"{max_tilt_deg:.0f}); tilt it less")
    return pose


def poses_of_views(images, board, calib: Calibration, *, pattern_model: bool = False, progress=None):
    """The board pose in each image. Returns (poses, rejected): poses as (index, name, BoardPose); a view
    whose pose fails goes to `rejected` as {"name", "reason"}, so the report can say why it was left out."""
    poses, rejected = [], []
    for i, path in enumerate(images):
        name = Path(path).name
        if progress:
            progress(f"board pose in {name} ({i + 1}/{len(images)})")
        det = detect(load_image(path), board, name)
        try:
            poses.append((i, name, board_pose(det, calib, pattern_model=pattern_model)))
        except PoseError as exc:
            rejected.append({"name": name, "reason": str(exc).split(": ", 1)[-1]})
    return poses, rejected


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    c = (np.trace(r_a.T @ r_b) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))

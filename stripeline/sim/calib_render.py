"""Renderer of calibration images with ground truth: boards at poses, the laser line on the plate, belt and motion."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..calibration import Calibration, Plane
from ..edge.calib.board import Board


def pose(rx_deg: float = 0.0, ry_deg: float = 0.0, rz_deg: float = 0.0, t=(0.0, 0.0, 500.0),
         centre_on: Board | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of a board in camera coordinates: rotations about x, then y, then z (degrees).

    With `centre_on`, t is where the board's centre lands (not its corner), which keeps boards in view.
    """
    rx, ry, rz = np.radians([rx_deg, ry_deg, rz_deg])
    rot_x = np.array([[1, 0, 0], [0, np.cos(rx), -np.sin(rx)], [0, np.sin(rx), np.cos(rx)]])
    rot_y = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    rot_z = np.array([[np.cos(rz), -np.sin(rz), 0], [np.sin(rz), np.cos(rz), 0], [0, 0, 1]])
    rot = rot_z @ rot_y @ rot_x
    t = np.asarray(t, dtype=float)
    if centre_on is not None:
        w, h = centre_on.size_mm
        t = t - rot @ np.array([w / 2, h / 2, 0.0])
    return rot, t


@dataclass
class View:
    """One rendered image and what is true about it."""

    image: np.ndarray  # uint8, (h, w) grey or (h, w, 3) BGR
    rotation: np.ndarray  # board -> camera
    translation: np.ndarray
    corners_px: np.ndarray  # true pixel positions of all board corners (N, 2), in Board.object_points order
    board_plane: Plane  # the board surface in camera coordinates


class CalibRenderer:
    """Renders a board seen by one camera (its Calibration), optionally with the laser sheet across it.

    Pixel centres are at integer coordinates (OpenCV's convention); each pixel averages
    `supersample`^2 rays, and an optical blur and sensor noise follow, so corner positions are
    realistic to a few hundredths of a pixel.
    """

    def __init__(self, camera: Calibration, board: Board, *, px_per_mm: float = 8.0, margin_mm: float | None = None,
                 supersample: int = 3):
        self.camera, self.board, self.k = camera, board, supersample
        self.margin_mm = board.square_mm if margin_mm is None else margin_mm
        self.px_per_mm = px_per_mm
        self.texture = board.image(px_per_mm, self.margin_mm).astype(np.float32) / 255.0
        w, h = camera.image_size
        k = supersample
        offsets = (np.arange(k) + 0.5) / k - 0.5
        us = (np.arange(w)[:, None] + offsets[None, :]).ravel()
        vs = (np.arange(h)[:, None] + offsets[None, :]).ravel()
        uu, vv = np.meshgrid(us, vs)
        # The ray of every sub-pixel sample is fixed for a camera: compute it once, reuse it per view.
        self.rays = camera.rays(np.column_stack([uu.ravel(), vv.ravel()])).reshape(h * k, w * k, 3)

    def render(self, rotation: np.ndarray, translation: np.ndarray, *, laser: Plane | None = None,
               laser_only: bool = False, laser_sigma_mm: float = 0.35, laser_gain: float = 0.35,
               colour: bool = False, white: float = 0.80, black: float = 0.10, background: float = 0.25,
               blur_px: float = 0.6, noise: float = 1.0, rng: np.random.Generator | None = None) -> View:
        rng = rng if rng is not None else np.random.default_rng(0)
        normal = rotation[:, 2]
        d = float(normal @ translation)
        denom = self.rays @ normal
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(np.abs(denom) > 1e-9, d / denom, -1.0)
        points = self.rays * depth[..., None]
        local = (points - translation) @ rotation  # board coordinates of each sample
        s = self.px_per_mm
        map_x = ((local[..., 0] + self.margin_mm) * s - 0.5).astype(np.float32)
        map_y = ((local[..., 1] + self.margin_mm) * s - 0.5).astype(np.float32)
        albedo = cv2.remap(self.texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
        on_plate = (albedo >= 0) & (depth > 0)
        # Printed black is not perfectly black; the plate seen obliquely is a little darker (cosine).
        shade = np.clip(np.abs(denom) / np.linalg.norm(self.rays, axis=-1), 0, 1) ** 0.5
        grey = np.where(on_plate, (black + (white - black) * np.clip(albedo, 0, 1)) * shade, background)
        red = np.zeros_like(grey)
        if laser is not None:
            dist = np.abs(points @ laser.normal - laser.d)
            # A dark print absorbs more of the laser than white paper does.
            reflect = 0.35 + 0.65 * np.clip(albedo, 0, 1)
            red = np.where(on_plate, laser_gain * reflect * np.exp(-0.5 * (dist / laser_sigma_mm) ** 2), 0.0)
        if laser_only:
            grey = np.zeros_like(grey)
        if colour:
            img = np.stack([grey + 0.08 * red, grey + 0.08 * red, grey + red], axis=-1)
        else:
            img = grey + 0.6 * red  # a monochrome sensor sees the red laser, less strongly
        img = self._downsample(img.astype(np.float32))
        if blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_px)
        img = img * 255.0 + rng.normal(0.0, noise, img.shape)
        image = np.clip(np.round(img), 0, 255).astype(np.uint8)
        corners = self.camera.project(self.board.object_points() @ rotation.T + translation)
        return View(image, rotation, translation, corners, Plane.from_normal_d(normal, d))

    def _downsample(self, img: np.ndarray) -> np.ndarray:
        k = self.k
        h, w = img.shape[0] // k, img.shape[1] // k
        return img.reshape(h, k, w, k, *img.shape[2:]).mean(axis=(1, 3))


def station_camera(model: str = "brown", size=(640, 480), f: float = 820.0) -> Calibration:
    """A plausible station camera (moderate barrel distortion) to render with; it is the ground truth."""
    w, h = size
    data = {"image_size": [w, h], "camera_matrix": [[f, 0, w / 2 + 6.5], [0, f * 1.002, h / 2 - 4.0], [0, 0, 1]],
            "dist_coeffs": [-0.18, 0.09, 0.0004, -0.0003, 0.0]}
    if model == "division":
        data.update(dist_coeffs=[0, 0, 0, 0, 0], distortion_model="division", division_kappa=-0.21)
    return Calibration.from_dict(data, require=())


def station_laser_plane(alpha_deg: float = 30.0, crossing_z: float = 500.0) -> Plane:
    """A light sheet along the image x axis, tilted alpha from the optical axis, crossing it at crossing_z."""
    a = np.radians(alpha_deg)
    normal = np.array([0.0, np.cos(a), -np.sin(a)])
    return Plane.from_normal_d(normal, float(normal @ [0, 0, crossing_z]))

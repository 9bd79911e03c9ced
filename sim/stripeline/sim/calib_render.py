"""Renderer of calibration images with ground truth: boards at poses, the laser line on the plate, belt and motion."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stripeline.edge.calibration import Calibration, Plane
from stripeline.edge.calib.board import Board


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
               blur_px: float = 0.6, noise: float = 1.0, bare: bool = False,
               rng: np.random.Generator | None = None) -> View:
        """The board at (rotation, translation); `bare` renders an unprinted plane (e.g. the empty belt)."""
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
        if bare:
            albedo = np.full_like(albedo, 0.55)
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


# ---- a whole station's calibration session ---------------------------------------------------------

BELT_TILT_DEG = 10.0  # the camera looks down at the belt, its axis 10 deg from the belt normal
CAMERA_HEIGHT_MM = 560.0
MM_PER_COUNT = 0.05


def station_truth(model: str = "brown") -> dict:
    """Ground truth of the simulated station: camera, light sheet, belt plane and motion per count."""
    cam = station_camera(model)
    tilt = np.radians(BELT_TILT_DEG)
    rot = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    up = rot @ [0.0, 0.0, -1.0]  # belt normal, pointing to the camera
    along = rot @ [0.0, 1.0, 0.0]  # belt travel
    belt = Plane(up, -CAMERA_HEIGHT_MM)
    laser = station_laser_plane(30.0, CAMERA_HEIGHT_MM - 60.0)
    return {"camera": cam, "laser_plane": laser, "belt_plane": belt, "motion_per_count": MM_PER_COUNT * along,
            "belt_rotation": rot}


def camera_poses(board: Board, camera: Calibration, count: int = 20, seed: int = 11,
                 tilt_deg=(25.0, 50.0)) -> list[tuple[np.ndarray, np.ndarray]]:
    """Views as a careful user takes them: the whole board in view, tilted 25-50 deg every way, all over the image.

    Strong tilts are what pin the focal length down (frontal views only fix it up to the distance).
    """
    rng = np.random.default_rng(seed)
    w, h = camera.image_size
    out = []
    while len(out) < count:
        tilt, azimuth = rng.uniform(*tilt_deg), np.radians(rng.uniform(0, 360))
        rot, t = pose(tilt * np.cos(azimuth), tilt * np.sin(azimuth), rng.uniform(-30, 30),
                      (rng.uniform(-90, 90), rng.uniform(-70, 70), rng.uniform(420, 600)), centre_on=board)
        px = camera.project(board.object_points() @ rot.T + t)
        if px.min() >= 8 and px[:, 0].max() <= w - 8 and px[:, 1].max() <= h - 8:
            out.append((rot, t))
    return out


def plate_on_belt(board: Board, truth: dict, thickness_mm: float, offset=(0.0, 0.0), yaw_deg: float = 0.0):
    """Pose of the plate lying on the belt (its top `thickness_mm` above it), shifted along the belt."""
    rot_belt = truth["belt_rotation"]
    yaw = np.radians(yaw_deg)
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    rot = rot_belt @ rz  # board z (into the board) points down, away from the camera
    belt = truth["belt_plane"]
    foot = np.array([0.0, 0.0, belt.d / belt.normal[2]])  # where the optical axis meets the belt
    top = foot + thickness_mm * belt.normal + rot_belt @ [offset[0], offset[1], 0.0]
    w, h = board.size_mm
    return rot, top - rot @ [w / 2, h / 2, 0.0]


def laser_poses(board: Board, truth: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """The plate held at three heights above the belt, tilted differently, under the light sheet."""
    out = []
    for height, rx, ry in ((10.0, 0.0, 0.0), (45.0, 12.0, -8.0), (80.0, -10.0, 10.0), (30.0, 5.0, 15.0)):
        rot, t = plate_on_belt(board, truth, height)
        extra, _ = pose(rx, ry, 0.0)
        centre = t + rot @ [board.size_mm[0] / 2, board.size_mm[1] / 2, 0]
        # Slide the plate along the belt so the laser line crosses it near its middle.
        along = truth["motion_per_count"] / np.linalg.norm(truth["motion_per_count"])
        laser = truth["laser_plane"]
        shift = (laser.d - laser.normal @ centre) / (laser.normal @ along)
        centre = centre + shift * along
        rot2 = rot @ extra
        out.append((rot2, centre - rot2 @ [board.size_mm[0] / 2, board.size_mm[1] / 2, 0]))
    return out


def write_station_set(out_dir, board_spec: str = "chessboard:9x6:25", model: str = "brown", colour: bool = True,
                      seed: int = 1, thickness_mm: float = 3.0) -> dict:
    """Render a whole calibration session into out_dir and return its ground truth (also in truth.json).

    camera_XX.png (20 board views), laser_XX_on.png / laser_XX_off.png (plate under the light sheet),
    motion_A.png / motion_B.png (plate on the belt at two encoder counts), belt_XX.png (plate on the belt),
    belt_laser.png (laser on the bare belt).
    """
    import json
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    board = Board.parse(board_spec)
    truth = station_truth(model)
    cam = truth["camera"]
    renderer = CalibRenderer(cam, board)
    files = {"camera": [], "laser": [], "motion": [], "belt": []}
    for i, (rot, t) in enumerate(camera_poses(board, cam)):
        name = out / f"camera_{i:02d}.png"
        cv2.imwrite(str(name), renderer.render(rot, t, colour=colour, rng=rng).image)
        files["camera"].append(name.name)
    for i, (rot, t) in enumerate(laser_poses(board, truth)):
        on, off = out / f"laser_{i:02d}_on.png", out / f"laser_{i:02d}_off.png"
        cv2.imwrite(str(on), renderer.render(rot, t, laser=truth["laser_plane"], colour=colour, rng=rng).image)
        cv2.imwrite(str(off), renderer.render(rot, t, colour=colour, rng=rng).image)
        files["laser"].append([on.name, off.name])
    counts = (1000, 2200)
    start = plate_on_belt(board, truth, thickness_mm, offset=(0.0, -30.0), yaw_deg=3.0)
    for label, count in zip("AB", counts):
        shift = truth["motion_per_count"] * (count - counts[0])
        name = out / f"motion_{label}.png"
        cv2.imwrite(str(name), renderer.render(start[0], start[1] + shift, colour=colour, rng=rng).image)
        files["motion"].append(name.name)
    for i, (offset, yaw) in enumerate((((-30.0, 20.0), -8.0), ((35.0, -25.0), 12.0))):
        rot, t = plate_on_belt(board, truth, thickness_mm, offset=offset, yaw_deg=yaw)
        name = out / f"belt_{i:02d}.png"
        cv2.imwrite(str(name), renderer.render(rot, t, colour=colour, rng=rng).image)
        files["belt"].append(name.name)
    rot, t = plate_on_belt(board, truth, 0.0)
    name = out / "belt_laser.png"
    cv2.imwrite(str(name), renderer.render(rot, t, laser=truth["laser_plane"], colour=colour, bare=True, rng=rng).image)
    files["belt_laser"] = name.name
    data = {"board": board.spec, "thickness_mm": thickness_mm, "counts": list(counts), "files": files,
            "camera": cam.to_dict(), "laser_plane": truth["laser_plane"].to_json(),
            "belt_plane": truth["belt_plane"].to_json(),
            "motion_per_count": [float(v) for v in truth["motion_per_count"]]}
    (out / "truth.json").write_text(json.dumps(data, indent=2) + "\n")
    return data

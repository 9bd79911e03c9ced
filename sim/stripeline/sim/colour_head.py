"""Renders the colour head (one camera + one projector above the belt) seeing a part, with ground truth.

Independent of the code under test (stripeline.edge.colour, stripeline.edge.oneshot.single): the image is made
by stripeline.sim.procam_render (camera rays through cv2.undistortPointsIter, scene points into the projector by
cv2.projectPoints), each part met by its own exact convex ray entry (stripeline.sim.laser_parts.PartSpec), the
belt by a plane.  Steps are two abutting boxes.

Frames (mm): the laser head's map frame M (x across the belt, y along the motion, z up; a belt point at y = Y
passed under the laser when encoder * mm_per_count = Y).  The head stands `head_offset_mm` downstream of the
laser: at count E the belt point under the head's axis has map y = E * mm_per_count - head_offset_mm.  The
head frame H is M shifted so that point is its origin; the camera's pose in H is the rig's truth.

Demo size: 640x480 camera, 1024x768 projector (docs/colour.md gives the time per part).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from .laser_parts import PartSpec, height_field
from .procam_render import Plane, ProcamScene, flat, render

CAMERA_SIZE = (640, 480)
PROJECTOR_SIZE = (1024, 768)
HEAD_OFFSET_MM = 300.0  # laser line -> colour head's axis, downstream


def _look_at(centre: np.ndarray, target: np.ndarray, up_hint: np.ndarray) -> np.ndarray:
    """Rows: a camera's x, y, z axes (z along the view) in the frame of `centre`/`target`, y roughly `up_hint`."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(up_hint, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])


@dataclass(frozen=True)
class HeadRig:
    """The colour head's truth: its procam intrinsics and pose, and where it stands on the line."""

    cam_size: tuple = CAMERA_SIZE
    cam_f: float = 1500.0  # px at 640 wide: 0.28 mm per pixel on the belt from 420 mm
    cam_height_mm: float = 420.0
    cam_tilt_deg: tuple = (2.0, -1.5)  # about H's x and y: a head never hangs exactly level
    cam_yaw_deg: float = 1.2
    cam_xy_mm: tuple = (3.0, -2.0)  # the camera centre's (x, y) in H
    proj_size: tuple = PROJECTOR_SIZE
    proj_f: float = 2100.0
    baseline_mm: float = 110.0  # projector beside the camera, across the belt
    cam_dist: tuple = (-0.06, 0.05, 0.0004, -0.0003, 0.0)
    proj_dist: tuple = (0.02, -0.02, 0.0, 0.0, 0.0)
    head_offset_mm: float = HEAD_OFFSET_MM

    def camera_pose(self):
        """(R, c): camera frame <- H: X_cam = R (X_H - c)."""
        down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # looking down, image y along -H y
        tx, ty = (math.radians(a) for a in self.cam_tilt_deg)
        tilt = cv2.Rodrigues(np.array([tx, ty, math.radians(self.cam_yaw_deg)]))[0]
        R = down @ tilt.T
        c = np.array([self.cam_xy_mm[0], self.cam_xy_mm[1], self.cam_height_mm])
        return R, c

    def procam(self) -> dict:
        """procam_render's rig dict (also the fields of a procam calibration file, exact)."""
        w, h = self.cam_size
        s = w / 640.0
        cam_K = np.array([[self.cam_f * s, 0, (w - 1) / 2 + 3.0 * s], [0, self.cam_f * s * 1.001, (h - 1) / 2 - 2.0 * s],
                          [0, 0, 1]])
        pw, ph = self.proj_size
        proj_K = np.array([[self.proj_f, 0, (pw - 1) / 2 + 4.0], [0, self.proj_f * 1.001, (ph - 1) / 2 - 5.0], [0, 0, 1]])
        Rc, c = self.camera_pose()
        # The projector beside the camera (H's +x), aimed at the belt point under the camera.
        p_centre = c + np.array([self.baseline_mm, 0.0, 4.0])
        Rp_H = _look_at(p_centre, np.array([c[0], c[1], 0.0]), np.array([0.0, -1.0, 0.0]))
        # X_proj = Rp_H (X_H - p) and X_H = Rc^T X_cam + c  =>  R = Rp_H Rc^T, T = Rp_H (c - p)
        R = Rp_H @ Rc.T
        T = Rp_H @ (c - p_centre)
        return {"cam_K": cam_K, "cam_dist": np.asarray(self.cam_dist, float), "cam_size": [w, h],
                "proj_K": proj_K, "proj_dist": np.asarray(self.proj_dist, float), "proj_size": [pw, ph],
                "R": R, "T": T}

    def head_origin_y(self, fire_count: float, mm_per_count: float) -> float:
        """Map y of H's origin when the head fires at `fire_count`."""
        return float(fire_count) * mm_per_count - self.head_offset_mm

    def cam_to_map(self, fire_count: float, mm_per_count: float):
        """(R, t): the true X_map = R X_cam + t at this count (what the rig-to-belt calibration should find)."""
        Rc, c = self.camera_pose()
        return Rc.T.copy(), c + np.array([0.0, self.head_origin_y(fire_count, mm_per_count), 0.0])

    def fire_count_for(self, y_map: float, mm_per_count: float) -> int:
        """The count at which a part centred at map y is under the head's axis (what the MCU schedules)."""
        return int(round((y_map + self.head_offset_mm) / mm_per_count))


class MapSurface:
    """A surface given in the map frame (a PartSpec's exact convex entry), seen from the camera frame."""

    def __init__(self, part: PartSpec, R: np.ndarray, t: np.ndarray, albedo):
        self.part, self.R, self.t, self.albedo = part, R, t, tuple(albedo)  # X_map = R X_cam + t

    def hit(self, o, d):
        d = np.asarray(d, float)
        om = np.ascontiguousarray(np.broadcast_to(np.asarray(o, float) @ self.R.T + self.t, d.shape))
        dm = d @ self.R.T
        # Only rays passing over the part's footprint between the belt and its top can meet it (most miss):
        # the exact entry is computed for those alone.
        x0, x1, y0, y1 = self.part.bounds()
        top = self.part.height_mm + self.part._top_half_range() + 1.0
        dz = np.where(np.abs(dm[:, 2]) > 1e-12, dm[:, 2], 1e-12)
        ta, tb = (0.0 - om[:, 2]) / dz, (top - om[:, 2]) / dz
        t0, t1 = np.maximum(np.minimum(ta, tb), 0.0), np.maximum(np.maximum(ta, tb), 0.0)
        pa, pb = om + t0[:, None] * dm, om + t1[:, None] * dm
        near = ((np.minimum(pa[:, 0], pb[:, 0]) <= x1 + 1) & (np.maximum(pa[:, 0], pb[:, 0]) >= x0 - 1)
                & (np.minimum(pa[:, 1], pb[:, 1]) <= y1 + 1) & (np.maximum(pa[:, 1], pb[:, 1]) >= y0 - 1) & (t1 > 0))
        idx = np.flatnonzero(near)
        t = np.full(len(d), np.inf)
        normal = np.zeros_like(d)
        if len(idx):
            t_in, _, n = self.part.ray_entry(om[idx], dm[idx], t_min=1e-6)
            # Only the part above the belt: its z >= 0 face coincides with the belt plane, which wins there.
            t[idx] = np.where(np.isfinite(t_in), t_in, np.inf)
            normal[idx] = n @ self.R
        return t, normal


@dataclass
class HeadScene:
    """What is on the belt under the head at the shot, and how the shot looks."""

    parts: list  # PartSpec in map coordinates
    fire_count: int
    mm_per_count: float = 0.05
    belt_albedo: tuple = (0.55, 0.55, 0.52)
    part_albedo: list | None = None  # per part (r, g, b); default light grey
    ambient: float = 0.03
    noise: float = 1.2
    gain: float = 0.85  # share of 255 for full white on albedo 1 at the belt (brighter above it: closer)
    covered: str | None = None  # None, "lens" (lens covered: dark noise) or "flash" (projector did not fire)
    seed: int = 0


@dataclass
class HeadShot:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    truth_points: np.ndarray | None  # (H, W, 3) camera-frame mm, NaN where no surface
    rig: HeadRig
    scene: HeadScene


def render_shot(rig: HeadRig, scene: HeadScene, pattern_image: np.ndarray, *, supersample: int = 2,
                with_truth: bool = False) -> HeadShot:
    """The head's camera image of `scene` under `pattern_image` (RGB at the projector's size)."""
    pr = rig.procam()
    R, t = rig.cam_to_map(scene.fire_count, scene.mm_per_count)
    # The belt (map z = 0) in the camera frame: normal R^T e_z, through the point R^T (0 - t).
    normal = R.T @ np.array([0.0, 0.0, 1.0])
    point = R.T @ (np.array([0.0, 0.0, 0.0]) - t)
    objects = [Plane(tuple(point), tuple(normal), tuple(scene.belt_albedo))]
    albedos = scene.part_albedo or [(0.8, 0.8, 0.78)] * len(scene.parts)
    objects += [MapSurface(p, R, t, a) for p, a in zip(scene.parts, albedos)]
    # procam_render's light falls off as (650 mm / distance)^2: the gain is given at the belt's distance
    gain = scene.gain * (rig.cam_height_mm / 650.0) ** 2
    ps = ProcamScene(objects, ambient=(scene.ambient,) * 3, noise=scene.noise, gain=gain,
                     supersample=supersample, seed=scene.seed, projector_gamma=2.2)
    w, h = rig.cam_size
    if scene.covered == "lens":
        rng = np.random.default_rng(scene.seed)
        image = np.clip(np.rint(rng.normal(2.0, scene.noise, (h, w, 3))), 0, 255).astype(np.uint8)
        return HeadShot(image, None, rig, scene)
    if scene.covered == "flash":
        pattern_image = flat(pr, 0)
    elif scene.covered is not None:
        raise ValueError(f"covered must be None, 'lens' or 'flash', got {scene.covered!r}")
    cap = render(pr, ps, pattern_image, with_truth=with_truth, supersample=supersample)
    return HeadShot(cap.image, cap.points if with_truth else None, rig, scene)


# ---- ground truth ----------------------------------------------------------------------------------------------

def truth_heightmap(parts, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Exact heights on a grid (rows ys, columns xs), map frame."""
    xx, yy = np.meshgrid(xs, ys)
    return height_field(parts, xx, yy)


def truth_measurements(parts) -> dict:
    """A part's (or a step's: abutting boxes) true max height, volume and footprint."""
    ts = [p.truth() for p in parts]
    return {"max_height_mm": max(t["max_height_mm"] for t in ts), "volume_mm3": sum(t["volume_mm3"] for t in ts),
            "footprint_mm2": sum(t["footprint_mm2"] for t in ts)}


def random_part(rng: np.random.Generator, y_mm: float, kind: str | None = None) -> list[PartSpec]:
    """One seeded random part (a list: a step is two boxes) centred near x = 0 at map y."""
    kind = kind or str(rng.choice(["box", "cylinder", "dome", "step"]))
    x = float(rng.uniform(-12, 12))
    if kind == "box":
        return [PartSpec("box", x, y_mm, height_mm=float(rng.uniform(8, 24)), width_mm=float(rng.uniform(22, 45)),
                         length_mm=float(rng.uniform(18, 40)), angle_deg=float(rng.uniform(0, 90)))]
    if kind == "cylinder":
        return [PartSpec("cylinder", x, y_mm, height_mm=float(rng.uniform(8, 24)), radius_mm=float(rng.uniform(12, 22)),
                         slope_deg=float(rng.choice([0.0, rng.uniform(5, 15)])), slope_dir_deg=float(rng.uniform(0, 360)))]
    if kind == "dome":
        return [PartSpec("dome", x, y_mm, height_mm=float(rng.uniform(6, 14)), radius_mm=float(rng.uniform(14, 22)))]
    if kind == "step":
        w, l1, l2 = float(rng.uniform(25, 40)), float(rng.uniform(15, 22)), float(rng.uniform(15, 22))
        h1, h2 = float(rng.uniform(14, 22)), float(rng.uniform(6, 11))
        y0 = y_mm - (l1 + l2) / 2
        return [PartSpec("box", x, y0 + l1 / 2, height_mm=h1, width_mm=w, length_mm=l1),
                PartSpec("box", x, y0 + l1 + l2 / 2, height_mm=h2, width_mm=w, length_mm=l2)]
    raise ValueError(f"kind must be box, cylinder, dome or step, got {kind!r}")


def random_albedo(rng: np.random.Generator) -> tuple:
    """A part's colour: light grey to dark, sometimes tinted (the head must read coloured and dark parts)."""
    base = float(rng.uniform(0.3, 0.85))
    tint = rng.uniform(0.75, 1.0, 3) if rng.random() < 0.5 else np.ones(3)
    return tuple(float(v) for v in base * tint)


def part_scene(rig: HeadRig, parts: list, *, mm_per_count: float = 0.05, seed: int = 0, **kw) -> HeadScene:
    """A scene with `parts` (map frame) shot when their centre is under the head's axis."""
    ys = [p.y_mm for p in parts]
    fire = rig.fire_count_for(0.5 * (min(ys) + max(ys)), mm_per_count)
    return HeadScene(parts, fire, mm_per_count, seed=seed, **kw)


def truth_section(rig: HeadRig, mm_per_count: float = 0.05) -> dict:
    """calibration.json's "colour_head" section with the rig's true transform (for tests and the demo)."""
    from stripeline.edge.colour.rig import procam_fields
    from stripeline.edge.oneshot.procam import from_fields

    R, t = rig.cam_to_map(0, mm_per_count)
    return {"procam": procam_fields(from_fields(rig.procam(), "truth")), "rotation": R.tolist(), "translation": t.tolist(),
            "quality": {"source": "stripeline.sim.colour_head (truth)"}}


def calibration_shots(rig: HeadRig, pattern_image: np.ndarray, *, mm_per_count: float = 0.05, places=(-35.0, 0.0, 35.0),
                      start_y: float = 1050.0, seed: int = 0, supersample: int = 1):
    """The rig-to-belt calibration's shots: the bare belt, and a box target at `places` across the belt.

    Returns (belt images, [(image, count, true centre (x, y), true height)]): the true centre stands for the
    laser head's measured centroid (the box's footprint centroid is its centre)."""
    empty = HeadScene([], rig.fire_count_for(start_y, mm_per_count), mm_per_count, seed=seed)
    belt = [render_shot(rig, empty, pattern_image, supersample=supersample).image]
    shots = []
    for i, x in enumerate(places):
        y = start_y + 60.0 * i
        target = PartSpec("box", float(x), y, height_mm=15.0, width_mm=40.0, length_mm=30.0, angle_deg=10.0 * i)
        scene = part_scene(rig, [target], mm_per_count=mm_per_count, seed=seed + 1 + i)
        # the shot fires a little late or early (the MCU's +-1 count and the part's place on the belt)
        scene.fire_count += (i - 1) * 40
        shots.append((render_shot(rig, scene, pattern_image, supersample=supersample).image, scene.fire_count,
                      (target.x_mm, target.y_mm), target.height_mm))
    return belt, shots

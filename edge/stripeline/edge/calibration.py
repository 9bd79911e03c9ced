"""The station's calibration file (calibration.json): loading, validation, and the camera geometry it defines.

All lengths are in mm and all geometry in camera coordinates (x right, y down, z along the optical axis).
The format is documented in docs/calibration.md. Required fields:

- ``image_size`` [w, h]; ``camera_matrix`` 3x3; ``dist_coeffs`` [k1, k2, p1, p2, k3] (OpenCV's Brown model)
- ``laser_plane`` {normal, d}: the light sheet is {X : normal.X = d}
- ``belt_plane`` {normal, d}: the belt; normal points up out of the belt, so height(X) = normal.X - d
- ``motion_per_count`` [3]: displacement of a point on the belt per encoder count

Optional: ``distortion_model`` "brown" (default) or "division" with ``division_kappa`` (HALCON's kappa,
here in normalised image coordinates: x_undistorted = x_distorted / (1 + kappa * r_distorted^2));
``quality`` (figures from the calibration procedure); any other field is kept and written back.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .errors import CalibrationError
from .files import read_json

PLANE_FIELDS = ("laser_plane", "belt_plane")
GEOMETRY_FIELDS = ("laser_plane", "belt_plane", "motion_per_count")
CAMERA_FIELDS = ("image_size", "camera_matrix", "dist_coeffs")
ALL_REQUIRED = CAMERA_FIELDS + GEOMETRY_FIELDS


@dataclass(frozen=True)
class Plane:
    """A plane {X : normal.X = d} with a unit normal."""

    normal: np.ndarray
    d: float

    @classmethod
    def from_normal_d(cls, normal, d) -> "Plane":
        n = np.asarray(normal, dtype=float).reshape(3)
        length = float(np.linalg.norm(n))
        return cls(n / length, float(d) / length)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        return points @ self.normal - self.d

    def to_json(self) -> dict:
        return {"normal": [float(v) for v in self.normal], "d": float(self.d)}


@dataclass
class Calibration:
    """One station's calibration. Fields a partial calibration has not reached yet are None."""

    image_size: tuple[int, int]
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    distortion_model: str = "brown"
    division_kappa: float = 0.0
    laser_plane: Plane | None = None
    belt_plane: Plane | None = None
    motion_per_count: np.ndarray | None = None
    quality: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)

    # ---- construction -------------------------------------------------------------------------

    @classmethod
    def from_dict(cls, data: dict, require=ALL_REQUIRED, source: str = "calibration") -> "Calibration":
        """Build and validate; `require` lists the fields this use cannot do without."""
        if not isinstance(data, dict):
            raise CalibrationError(f"{source}: expected a JSON object at the top level")
        # Name every missing field, in a fixed order, so one run of the message says all that is to do.
        missing = [name for name in dict.fromkeys(CAMERA_FIELDS + tuple(require)) if data.get(name) is None]
        if missing:
            steps = {"laser_plane": "laser-plane", "belt_plane": "belt", "motion_per_count": "motion"}
            todo = sorted({steps.get(name, "camera") for name in missing})
            fields = ", ".join(f"'{name}'" for name in missing)
            raise CalibrationError(
                f"{source}: required field{'s' if len(missing) > 1 else ''} {fields} "
                f"{'are' if len(missing) > 1 else 'is'} missing; run 'stripeline calibrate "
                f"{' / '.join(todo)}' or add {'them' if len(missing) > 1 else 'it'} by hand (see docs/calibration.md)")

        image_size = _vector(data, "image_size", 2, source)
        if not all(v > 0 and float(v).is_integer() for v in image_size):
            raise CalibrationError(f"{source}: 'image_size' must be two positive whole numbers [w, h], got {list(image_size)}")
        width, height = int(image_size[0]), int(image_size[1])

        camera_matrix = _matrix(data, "camera_matrix", (3, 3), source)
        fx, fy, cx, cy = camera_matrix[0, 0], camera_matrix[1, 1], camera_matrix[0, 2], camera_matrix[1, 2]
        if fx <= 0 or fy <= 0:
            raise CalibrationError(f"{source}: 'camera_matrix' focal lengths must be positive (fx={fx}, fy={fy})")
        if not (0 <= cx <= width and 0 <= cy <= height):
            raise CalibrationError(
                f"{source}: 'camera_matrix' principal point ({cx:.1f}, {cy:.1f}) lies outside the {width}x{height} image")
        if abs(camera_matrix[2, 2] - 1) > 1e-9 or np.any(np.abs(camera_matrix[2, :2]) > 1e-9) or abs(camera_matrix[1, 0]) > 1e-9:
            raise CalibrationError(f"{source}: 'camera_matrix' must have the form [[fx,s,cx],[0,fy,cy],[0,0,1]]")

        dist = np.asarray(data["dist_coeffs"], dtype=float).ravel() if _is_numeric_list(data["dist_coeffs"]) else None
        if dist is None or dist.size not in (4, 5) or not np.all(np.isfinite(dist)):
            raise CalibrationError(f"{source}: 'dist_coeffs' must be [k1, k2, p1, p2, k3] (finite numbers)")
        if dist.size == 4:
            dist = np.append(dist, 0.0)

        model = data.get("distortion_model", "brown")
        if model not in ("brown", "division"):
            raise CalibrationError(f"{source}: 'distortion_model' must be 'brown' or 'division', got {model!r}")
        kappa = float(data.get("division_kappa", 0.0))
        if model == "division" and "division_kappa" not in data:
            raise CalibrationError(f"{source}: 'distortion_model' is 'division' but 'division_kappa' is missing")
        if not math.isfinite(kappa):
            raise CalibrationError(f"{source}: 'division_kappa' must be a finite number")

        planes = {name: _plane(data, name, source) if data.get(name) is not None else None for name in PLANE_FIELDS}
        motion = _vector(data, "motion_per_count", 3, source) if data.get("motion_per_count") is not None else None
        if motion is not None and np.linalg.norm(motion) == 0:
            raise CalibrationError(f"{source}: 'motion_per_count' is zero: the belt would never move")

        known = set(ALL_REQUIRED) | {"distortion_model", "division_kappa", "quality"}
        calib = cls(
            image_size=(width, height), camera_matrix=camera_matrix, dist_coeffs=dist,
            distortion_model=model, division_kappa=kappa,
            laser_plane=planes["laser_plane"], belt_plane=planes["belt_plane"], motion_per_count=motion,
            quality=dict(data.get("quality") or {}),
            extras={k: v for k, v in data.items() if k not in known},
        )
        calib._check_consistency(source)
        return calib

    @classmethod
    def load(cls, path, require=ALL_REQUIRED) -> "Calibration":
        path = Path(path)
        data = read_json(path, CalibrationError, "calibration file", "run 'stripeline calibrate' or give --calib")
        return cls.from_dict(data, require=require, source=str(path))

    def _check_consistency(self, source: str) -> None:
        belt, laser = self.belt_plane, self.laser_plane
        if belt is not None:
            camera_height = -belt.d  # height of the camera centre (the origin) above the belt
            if camera_height <= 0:
                raise CalibrationError(
                    f"{source}: 'belt_plane' puts the camera {camera_height:.1f} mm above the belt; its normal must "
                    f"point up towards the camera (flip the signs of normal and d)")
        if laser is not None and abs(laser.d) < 1e-9:
            raise CalibrationError(f"{source}: 'laser_plane' passes through the camera centre: nothing can be triangulated")
        if belt is not None and laser is not None:
            angle = math.degrees(math.acos(min(1.0, abs(float(belt.normal @ laser.normal)))))
            if angle < 5:
                raise CalibrationError(
                    f"{source}: 'laser_plane' is within {angle:.1f} deg of parallel to 'belt_plane': the light "
                    f"sheet must cross the belt")
        if belt is not None and self.motion_per_count is not None:
            m = self.motion_per_count
            off_plane = math.degrees(math.asin(min(1.0, abs(float(m @ belt.normal)) / float(np.linalg.norm(m)))))
            if off_plane > 10:
                raise CalibrationError(
                    f"{source}: 'motion_per_count' leaves the belt plane by {off_plane:.1f} deg; the belt moves "
                    f"within its own plane (check the motion calibration)")

    def to_dict(self) -> dict:
        out = dict(self.extras)
        out.update({
            "image_size": [int(v) for v in self.image_size],
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": [float(v) for v in self.dist_coeffs],
            "distortion_model": self.distortion_model,
        })
        if self.distortion_model == "division":
            out["division_kappa"] = float(self.division_kappa)
        for name in PLANE_FIELDS:
            plane = getattr(self, name)
            if plane is not None:
                out[name] = plane.to_json()
        if self.motion_per_count is not None:
            out["motion_per_count"] = [float(v) for v in self.motion_per_count]
        if self.quality:
            out["quality"] = self.quality
        return out

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    # ---- camera geometry --------------------------------------------------------------------

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) -> ideal normalised image coordinates (N, 2)."""
        pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        if self.distortion_model == "division":
            k = self.camera_matrix
            y = (pixels[:, 1] - k[1, 2]) / k[1, 1]
            x = (pixels[:, 0] - k[0, 2] - k[0, 1] * y) / k[0, 0]
            scale = 1.0 / (1.0 + self.division_kappa * (x * x + y * y))
            return np.column_stack([x * scale, y * scale])
        if not np.any(self.dist_coeffs):
            k = self.camera_matrix
            y = (pixels[:, 1] - k[1, 2]) / k[1, 1]
            x = (pixels[:, 0] - k[0, 2] - k[0, 1] * y) / k[0, 0]
            return np.column_stack([x, y])
        # Iterative inverse of the Brown model; 20 iterations keep the residual far below 0.01 px
        # over the whole image even for strong barrel distortion.
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10)
        out = cv2.undistortPointsIter(pixels.reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs, None, None, criteria)
        return out.reshape(-1, 2)

    def distort(self, normalised: np.ndarray) -> np.ndarray:
        """Ideal normalised image coordinates (N, 2) -> pixel coordinates (N, 2)."""
        xy = np.asarray(normalised, dtype=np.float64).reshape(-1, 2)
        x, y = xy[:, 0], xy[:, 1]
        if self.distortion_model == "division":
            kappa = self.division_kappa
            r_u2 = x * x + y * y
            if kappa == 0:
                scale = np.ones_like(r_u2)
            else:
                # r_u = r_d / (1 + kappa r_d^2)  =>  kappa r_u r_d^2 - r_d + r_u = 0, the root near r_u.
                disc = np.clip(1.0 - 4.0 * kappa * r_u2, 0.0, None)
                scale = np.where(r_u2 > 0, 2.0 / (1.0 + np.sqrt(disc)), 1.0)
            xd, yd = x * scale, y * scale
        else:
            k1, k2, p1, p2, k3 = self.dist_coeffs[:5]
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        k = self.camera_matrix
        return np.column_stack([k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]])

    def project(self, points: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> pixel coordinates (N, 2) (points must lie in front, z > 0)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return self.distort(points[:, :2] / points[:, 2:3])

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) -> ray directions (N, 3) with z = 1, from the camera centre."""
        xy = self.undistort(pixels)
        return np.column_stack([xy, np.ones(len(xy))])

    def belt_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, origin): belt coordinates are R @ (X - origin); rows of R are the belt's x, y, z axes.

        y runs along the motion, z is the belt normal (up), x = y cross z completes a right-handed frame;
        the origin is the foot of the camera centre on the belt.
        """
        if self.belt_plane is None or self.motion_per_count is None:
            raise CalibrationError("the belt frame needs 'belt_plane' and 'motion_per_count'")
        z_axis = self.belt_plane.normal
        motion = self.motion_per_count - (self.motion_per_count @ z_axis) * z_axis
        y_axis = motion / np.linalg.norm(motion)
        x_axis = np.cross(y_axis, z_axis)
        origin = self.belt_plane.d * z_axis  # the point of the plane nearest the camera centre
        return np.vstack([x_axis, y_axis, z_axis]), origin

    @property
    def mm_per_count(self) -> float:
        if self.motion_per_count is None:
            raise CalibrationError("'motion_per_count' is not calibrated")
        return float(np.linalg.norm(self.motion_per_count))


def intersect_plane(rays: np.ndarray, plane: Plane) -> np.ndarray:
    """Points where rays from the origin (N, 3) meet a plane; NaN for rays parallel to it."""
    denom = rays @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(np.abs(denom) > 1e-12, plane.d / denom, np.nan)
    return rays * t[:, None]


def _is_numeric_list(value) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def _vector(data: dict, name: str, size: int, source: str) -> np.ndarray:
    value = data[name]
    if not _is_numeric_list(value) or np.asarray(value, dtype=float).shape != (size,):
        raise CalibrationError(f"{source}: '{name}' must be a list of {size} numbers, got {value!r}")
    vec = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(vec)):
        raise CalibrationError(f"{source}: '{name}' holds a non-finite number: {value!r}")
    return vec


def _matrix(data: dict, name: str, shape: tuple, source: str) -> np.ndarray:
    value = data[name]
    if not _is_numeric_list(value) or np.asarray(value, dtype=float).shape != shape:
        raise CalibrationError(f"{source}: '{name}' must be a {shape[0]}x{shape[1]} matrix of numbers")
    mat = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(mat)):
        raise CalibrationError(f"{source}: '{name}' holds a non-finite number")
    return mat


def _plane(data: dict, name: str, source: str) -> Plane:
    value = data[name]
    if not isinstance(value, dict) or "normal" not in value or "d" not in value:
        raise CalibrationError(f"{source}: '{name}' must be an object {{\"normal\": [nx, ny, nz], \"d\": d}}")
    normal = _vector(value, "normal", 3, f"{source}: {name}")
    try:
        d = float(value["d"])
    except (TypeError, ValueError):
        raise CalibrationError(f"{source}: '{name}.d' must be a number, got {value['d']!r}") from None
    if not math.isfinite(d):
        raise CalibrationError(f"{source}: '{name}.d' must be finite")
    if np.linalg.norm(normal) < 1e-9:
        raise CalibrationError(f"{source}: '{name}.normal' is the zero vector")
    return Plane.from_normal_d(normal, d)

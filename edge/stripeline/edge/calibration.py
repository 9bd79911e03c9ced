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
import numbers
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .errors import CalibrationError
from .files import read_json, write_text

PLANE_FIELDS = ("laser_plane", "belt_plane")
GEOMETRY_FIELDS = ("laser_plane", "belt_plane", "motion_per_count")
CAMERA_FIELDS = ("image_size", "camera_matrix", "dist_coeffs")
ALL_REQUIRED = CAMERA_FIELDS + GEOMETRY_FIELDS

# What a station camera and its belt encoder can be; beyond these a value is a mistake (or an attack on
# the per-pixel tables and the belt map, whose sizes follow from them).
MAX_IMAGE_SIDE = 16384
MAX_IMAGE_PIXELS = 128 * 10**6
ROUND_TRIP_PX = 0.5          # the distortion model must invert to within this over the whole image
MAX_LENS_STRETCH = 8.0       # a pixel's ray spacing within this factor of the pinhole's, everywhere
MM_PER_COUNT_RANGE = (1e-4, 10.0)  # 0.1 um (a fine linear encoder) .. 10 mm (a coarse wheel) per count
COUNTS_PER_PIXEL = (1.0, 10_000.0)  # encoder counts per pixel footprint along the belt
MOTION_QUALITY_TOLERANCE = 0.01     # motion_per_count vs. the mm/count its calibration step measured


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
        # Per-pixel tables (the triangulation LUT) are sized by the image: keep them a camera's size.
        if max(width, height) > MAX_IMAGE_SIDE or width * height > MAX_IMAGE_PIXELS:
            raise CalibrationError(f"{source}: 'image_size' {width}x{height} is beyond any camera this station "
                                   f"drives (at most {MAX_IMAGE_SIDE} px a side, {MAX_IMAGE_PIXELS // 10**6} "
                                   f"megapixels); give the camera's resolution")

        camera_matrix = _matrix(data, "camera_matrix", (3, 3), source)
        fx, fy, cx, cy = camera_matrix[0, 0], camera_matrix[1, 1], camera_matrix[0, 2], camera_matrix[1, 2]
        if fx <= 0 or fy <= 0:
            raise CalibrationError(f"{source}: 'camera_matrix' focal lengths must be positive (fx={fx}, fy={fy})")
        if not (0 <= cx <= width and 0 <= cy <= height):
            raise CalibrationError(
                f"{source}: 'camera_matrix' principal point ({cx:.1f}, {cy:.1f}) lies outside the {width}x{height} image")
        if abs(camera_matrix[2, 2] - 1) > 1e-9 or np.any(np.abs(camera_matrix[2, :2]) > 1e-9) or abs(camera_matrix[1, 0]) > 1e-9:
            raise CalibrationError(f"{source}: 'camera_matrix' must have the form [[fx,s,cx],[0,fy,cy],[0,0,1]]")

        raw_dist = data["dist_coeffs"]
        raw_dist = raw_dist.tolist() if isinstance(raw_dist, np.ndarray) else raw_dist
        if not isinstance(raw_dist, (list, tuple)) or len(raw_dist) not in (4, 5):
            raise CalibrationError(f"{source}: 'dist_coeffs' must be [k1, k2, p1, p2, k3] (finite numbers), "
                                   f"got {_show(raw_dist)}")
        dist = _array(raw_dist, (len(raw_dist),), "dist_coeffs", source, "[k1, k2, p1, p2, k3] (finite numbers)")
        if dist.size == 4:
            dist = np.append(dist, 0.0)

        model = data.get("distortion_model", "brown")
        if model not in ("brown", "division"):
            raise CalibrationError(f"{source}: 'distortion_model' must be 'brown' or 'division', got {_show(model)}")
        if model == "division" and "division_kappa" not in data:
            raise CalibrationError(f"{source}: 'distortion_model' is 'division' but 'division_kappa' is missing")
        kappa = _number(data.get("division_kappa", 0.0), "division_kappa", source)

        planes = {name: _plane(data, name, source) if data.get(name) is not None else None for name in PLANE_FIELDS}
        motion = _vector(data, "motion_per_count", 3, source) if data.get("motion_per_count") is not None else None
        if motion is not None and np.linalg.norm(motion) == 0:
            raise CalibrationError(f"{source}: 'motion_per_count' is zero: the belt would never move")

        known = set(ALL_REQUIRED) | {"distortion_model", "division_kappa", "quality"}
        calib = cls(
            image_size=(width, height), camera_matrix=camera_matrix, dist_coeffs=dist,
            distortion_model=model, division_kappa=kappa,
            laser_plane=planes["laser_plane"], belt_plane=planes["belt_plane"], motion_per_count=motion,
            quality=_quality(data.get("quality"), source),
            extras={k: v for k, v in data.items() if k not in known},
        )
        calib._check_consistency(source)
        if data.get("colour_head") is not None and motion is not None and planes["belt_plane"] is not None:
            from .colour.rig import ColourRig  # the optional colour head's section, checked (docs/colour.md)
            ColourRig.from_calibration(calib, source)
        return calib

    @classmethod
    def load(cls, path, require=ALL_REQUIRED) -> "Calibration":
        path = Path(path)
        data = read_json(path, CalibrationError, "calibration file", "run 'stripeline calibrate' or give --calib",
                         schema="calibration")
        return cls.from_dict(data, require=require, source=str(path))

    def _check_consistency(self, source: str) -> None:
        problem = self.lens_problem()
        if problem:
            name = "division_kappa" if self.distortion_model == "division" else "dist_coeffs"
            raise CalibrationError(f"{source}: '{name}' {problem}; re-run 'stripeline calibrate camera' with views "
                                   f"covering the whole image")
        belt, laser = self.belt_plane, self.laser_plane
        centre = self.rays(np.array([[self.camera_matrix[0, 2], self.camera_matrix[1, 2]]]))[0]
        if belt is not None:
            camera_height = -belt.d  # height of the camera centre (the origin) above the belt
            if camera_height <= 0:
                raise CalibrationError(
                    f"{source}: 'belt_plane' puts the camera {camera_height:.1f} mm above the belt; its normal must "
                    f"point up towards the camera (flip the signs of normal and d)")
            if not centre @ belt.normal < 0:
                raise CalibrationError(
                    f"{source}: 'belt_plane' is not below the camera: the optical axis points away from it "
                    f"(check the normal's direction, or re-run 'stripeline calibrate belt')")
        if laser is not None and abs(laser.d) < 1e-9:
            raise CalibrationError(f"{source}: 'laser_plane' passes through the camera centre: nothing can be triangulated")
        if laser is not None:
            along = float(centre @ laser.normal)
            if abs(along) < 1e-9 or laser.d / along <= 0:
                raise CalibrationError(
                    f"{source}: 'laser_plane' meets the optical axis behind the camera (or never): the sign of 'd' "
                    f"or of the normal is wrong; flip one of them or re-run 'stripeline calibrate laser-plane'")
        if belt is not None and laser is not None:
            angle = math.degrees(math.acos(min(1.0, abs(float(belt.normal @ laser.normal)))))
            if angle < 5:
                raise CalibrationError(
                    f"{source}: 'laser_plane' is within {angle:.1f} deg of parallel to 'belt_plane': the light "
                    f"sheet must cross the belt")
            if self.laser_on_belt_pixel() is None:
                raise CalibrationError(
                    f"{source}: 'laser_plane' crosses the belt outside the {self.image_size[0]}x{self.image_size[1]} "
                    f"image: the camera would never see the laser line on the belt (check 'd' and the normal, or "
                    f"re-run 'stripeline calibrate laser-plane')")
        if self.motion_per_count is not None:
            self._check_motion(source)

    def _check_motion(self, source: str) -> None:
        """The encoder's mm per count: within what encoders do, in the belt plane, and not coarser than a pixel."""
        m, belt = self.motion_per_count, self.belt_plane
        mm = float(np.linalg.norm(m))
        lo, hi = MM_PER_COUNT_RANGE
        if not lo <= mm <= hi:
            raise CalibrationError(
                f"{source}: 'motion_per_count' is {mm:.3g} mm per count, beyond any belt encoder ({lo:g}..{hi:g} mm "
                f"per count); re-run 'stripeline calibrate motion'")
        measured = (self.quality.get("motion") or {}).get("mm_per_count")
        if measured and abs(mm / measured - 1) > MOTION_QUALITY_TOLERANCE:
            raise CalibrationError(
                f"{source}: 'motion_per_count' ({mm:.6g} mm per count) differs from the {measured:.6g} mm per count "
                f"its calibration measured (quality.motion.mm_per_count); edited by hand? re-run "
                f"'stripeline calibrate motion'")
        if belt is None:
            return
        off_plane = math.degrees(math.asin(min(1.0, abs(float(m @ belt.normal)) / mm)))
        if off_plane > 10:
            raise CalibrationError(
                f"{source}: 'motion_per_count' leaves the belt plane by {off_plane:.1f} deg; the belt moves "
                f"within its own plane (check the motion calibration)")
        footprint = self.pixel_footprint_mm()
        if footprint is not None:
            counts = footprint / mm
            lo, hi = COUNTS_PER_PIXEL
            if not lo <= counts <= hi:
                raise CalibrationError(
                    f"{source}: 'motion_per_count' is {mm:.3g} mm per count, {counts:.3g} counts per "
                    f"{footprint:.3g} mm pixel on the belt; an encoder gives {lo:g}..{hi:g} counts per pixel "
                    f"(triggers come at whole counts): a typo? re-run 'stripeline calibrate motion'")

    def lens_problem(self) -> str | None:
        """Why the distortion model is no lens over this image (folds, crushes, does not invert), or None.

        Sampled on a grid over the whole image: every pixel must give a finite ray that distorts back to
        it, the rays must keep the pixels' order, and a pixel's ray spacing must stay within
        MAX_LENS_STRETCH of the pinhole's. Everything sized from the rays (the belt map's grid) is then
        bounded by the image's own size.
        """
        w, h = self.image_size
        nx = 33
        ny = max(9, int(round(nx * h / w)))
        xs, ys = np.linspace(0, w - 1, nx), np.linspace(0, h - 1, ny)
        u, v = np.meshgrid(xs, ys)
        pixels = np.column_stack([u.ravel(), v.ravel()])
        with np.errstate(all="ignore"):
            try:
                xy = self.undistort(pixels)
                back = self.distort(xy)
            except cv2.error:
                return "cannot be inverted over the image"
        if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(back))):
            return "gives no finite ray for some pixels"
        err = np.abs(back - pixels).max(axis=1)
        worst = int(err.argmax())
        if err[worst] > ROUND_TRIP_PX:
            px = pixels[worst]
            return (f"does not invert at pixel ({px[0]:.0f}, {px[1]:.0f}) ({err[worst]:.3g} px off): the coefficients "
                    f"are implausible for a {w}x{h} image")
        grid = xy.reshape(ny, nx, 2)
        k = self.camera_matrix
        with np.errstate(all="ignore"):
            along_x = np.diff(grid[..., 0], axis=1) * k[0, 0] / (xs[1] - xs[0])
            along_y = np.diff(grid[..., 1], axis=0) * k[1, 1] / (ys[1] - ys[0])
        low = min(float(along_x.min()), float(along_y.min()))
        high = max(float(along_x.max()), float(along_y.max()))
        if low <= 0:
            return "folds the image over itself (neighbouring pixels swap their order)"
        if low < 1 / MAX_LENS_STRETCH or high > MAX_LENS_STRETCH:
            factor = max(high, 1 / low)
            return (f"stretches a pixel's ray spacing {factor:.3g} times against the pinhole's (a lens: less than "
                    f"{MAX_LENS_STRETCH:g})")
        return None

    def laser_on_belt_pixel(self) -> np.ndarray | None:
        """The middle pixel of the laser line on the bare belt as the camera sees it (pinhole), or None if out of view."""
        belt, laser = self.belt_plane, self.laser_plane
        if belt is None or laser is None:
            return None
        direction = np.cross(laser.normal, belt.normal)
        if np.linalg.norm(direction) < 1e-9:
            return None
        point = np.linalg.solve(np.vstack([laser.normal, belt.normal, direction]), [laser.d, belt.d, 0.0])
        # The 3-D line's image is the line through the images of two of its points (homogeneous).
        k = self.camera_matrix
        line = np.linalg.inv(k).T @ np.cross(point, point + direction)
        w, h = self.image_size
        hits = []
        for edge_point, edge_dir in (((0, 0), (1, 0)), ((0, h), (1, 0)), ((0, 0), (0, 1)), ((w, 0), (0, 1))):
            a, b = np.array([*edge_point, 1.0]), np.array([*edge_dir, 0.0])
            denom = line @ b
            if abs(denom) > 1e-12:
                hit = a - (line @ a) / denom * b
                if -1e-6 <= hit[0] <= w + 1e-6 and -1e-6 <= hit[1] <= h + 1e-6:
                    hits.append(hit[:2])
        if len(hits) < 2:
            return None
        middle = (np.min(hits, axis=0) + np.max(hits, axis=0)) / 2
        ray = np.linalg.inv(k) @ np.array([*middle, 1.0])
        # In front of the camera on both planes (the line's part behind the camera projects onto the same image line).
        with np.errstate(divide="ignore", invalid="ignore"):
            t_belt, t_laser = belt.d / (ray @ belt.normal), laser.d / (ray @ laser.normal)
        if not (t_belt > 0 and t_laser > 0):
            return None
        return middle

    def pixel_footprint_mm(self) -> float | None:
        """How far along the motion one pixel reaches on the belt, where the laser line crosses it (else the centre)."""
        belt, m = self.belt_plane, self.motion_per_count
        if belt is None or m is None:
            return None
        pixel = self.laser_on_belt_pixel()
        if pixel is None:
            pixel = self.camera_matrix[:2, 2]
        rays = self.rays(np.array([pixel, pixel + [1.0, 0.0], pixel + [0.0, 1.0]]))
        points = intersect_plane(rays, belt)
        if not np.all(np.isfinite(points)):
            return None
        jacobian = np.column_stack([points[1] - points[0], points[2] - points[0]])  # mm per pixel, 3x2
        along = m - (m @ belt.normal) * belt.normal
        steps, *_ = np.linalg.lstsq(jacobian, along / np.linalg.norm(along), rcond=None)  # pixels per mm
        per_mm = float(np.linalg.norm(steps))
        return 1.0 / per_mm if per_mm > 0 else None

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
        write_text(path, json.dumps(self.to_dict(), indent=2) + "\n", CalibrationError, "calibration file")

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
        return self._newton_brown(out.reshape(-1, 2), pixels)

    def _newton_brown(self, xy: np.ndarray, pixels: np.ndarray, steps: int = 8) -> np.ndarray:
        """Polish the inverse with Newton steps on the Brown model (kept where they reduce the residual).

        OpenCV's fixed-point iteration stalls where the distortion's slope is steep (a strong k3 near the
        image edge, 10 px off there for a real four-view fit); Newton converges wherever the model is
        one-to-one, so what remains off is the model's fault, not the solver's.
        """
        k = self.camera_matrix
        target_y = (pixels[:, 1] - k[1, 2]) / k[1, 1]
        target = np.column_stack([(pixels[:, 0] - k[0, 2] - k[0, 1] * target_y) / k[0, 0], target_y])
        xy = np.where(np.isfinite(xy), xy, target)
        k1, k2, p1, p2, k3 = self.dist_coeffs[:5]

        def residual(pts):
            x, y = pts[:, 0], pts[:, 1]
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            return np.column_stack([xd, yd]) - target, radial, k1 + 2 * k2 * r2 + 3 * k3 * r2 * r2

        with np.errstate(all="ignore"):
            res, radial, slope = residual(xy)
            size = np.hypot(res[:, 0], res[:, 1])
            for _ in range(steps):
                if not np.any(size > 1e-9):  # normalised units: 1e-9 * f is far below a micro-pixel
                    break
                x, y = xy[:, 0], xy[:, 1]
                a = radial + 2 * x * x * slope + 2 * p1 * y + 6 * p2 * x
                b = 2 * x * y * slope + 2 * p1 * x + 2 * p2 * y
                d = radial + 2 * y * y * slope + 6 * p1 * y + 2 * p2 * x
                det = a * d - b * b
                step = np.column_stack([d * res[:, 0] - b * res[:, 1], a * res[:, 1] - b * res[:, 0]]) / det[:, None]
                trial = xy - step
                res_t, radial_t, slope_t = residual(trial)
                size_t = np.hypot(res_t[:, 0], res_t[:, 1])
                better = np.isfinite(size_t) & (size_t < size)
                xy = np.where(better[:, None], trial, xy)
                res = np.where(better[:, None], res_t, res)
                radial, slope = np.where(better, radial_t, radial), np.where(better, slope_t, slope)
                size = np.where(better, size_t, size)
        return xy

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


def _show(value) -> str:
    """A value for a message: short, and safe for an integer of more digits than Python prints."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return text if len(text) <= 80 else text[:77] + "..."


def _number(value, name: str, source: str) -> float:
    """A finite float from a JSON number (not a bool, a string or a list), or the error naming the field."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise CalibrationError(f"{source}: '{name}' must be a number, got {_show(value)}")
    try:
        out = float(value)
    except OverflowError:
        raise CalibrationError(f"{source}: '{name}' is too large for a number ({_show(value)})") from None
    if not math.isfinite(out):
        raise CalibrationError(f"{source}: '{name}' must be a finite number, got {_show(value)}")
    return out


def _array(value, shape: tuple, name: str, source: str, what: str) -> np.ndarray:
    """Nested lists of the given shape, every entry a finite number, as a float array."""
    def walk(v, depth):
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if depth == len(shape):
            return _number(v, name, source)
        if not isinstance(v, (list, tuple)) or len(v) != shape[depth]:
            raise CalibrationError(f"{source}: '{name}' must be {what}, got {_show(value)}")
        return [walk(item, depth + 1) for item in v]

    return np.array(walk(value, 0), dtype=float).reshape(shape)


def _vector(data: dict, name: str, size: int, source: str) -> np.ndarray:
    return _array(data[name], (size,), name, source, f"a list of {size} numbers")


def _matrix(data: dict, name: str, shape: tuple, source: str) -> np.ndarray:
    return _array(data[name], shape, name, source, f"a {shape[0]}x{shape[1]} matrix of numbers")


def _plane(data: dict, name: str, source: str) -> Plane:
    value = data[name]
    if not isinstance(value, dict) or "normal" not in value or "d" not in value:
        raise CalibrationError(f"{source}: '{name}' must be an object {{\"normal\": [nx, ny, nz], \"d\": d}}")
    normal = _array(value["normal"], (3,), f"{name}.normal", source, "a list of 3 numbers")
    d = _number(value["d"], f"{name}.d", source)
    if np.linalg.norm(normal) < 1e-9:
        raise CalibrationError(f"{source}: '{name}.normal' is the zero vector")
    return Plane.from_normal_d(normal, d)


# What the code reads from `quality` (the rest is kept as written): a number where present.
QUALITY_NUMBERS = {"camera": ("rms_px", "f_rel_sigma"), "motion": ("mm_per_count", "mm_per_count_sigma")}


def _quality(value, source: str) -> dict:
    """The `quality` object: figures of the calibration steps, each step's an object of its own."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise CalibrationError(f"{source}: 'quality' must be an object of each step's figures, got {_show(value)}; "
                               f"remove it or re-run the calibration steps")
    for step, entry in value.items():
        if step in QUALITY_NUMBERS or step in ("laser_plane", "belt"):
            if not isinstance(entry, dict):
                raise CalibrationError(f"{source}: 'quality.{step}' must be an object, got {_show(entry)}")
            for key in QUALITY_NUMBERS.get(step, ()):
                if entry.get(key) is not None:
                    _number(entry[key], f"quality.{step}.{key}", source)
    return dict(value)

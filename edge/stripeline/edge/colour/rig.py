"""The colour head's rig-to-belt transform: its camera frame -> the laser head's belt-fixed map frame, at a count.

X_map = rotation @ X_cam + translation + [0, fire_count * mm_per_count_y, 0]: the head's camera is fixed to
the station, the map to the belt, so the belt's travel since count 0 (the laser's y_of_encoder) is added
along y.  Stored in calibration.json under "colour_head" (optional; docs/colour.md), with the head's procam
calibration inline:

    "colour_head": {"procam": {... stripeline.edge.oneshot.procam format ...},
                    "rotation": [[3 numbers] x 3], "translation": [x, y, z] (mm),
                    "quality": {"belt_rms_mm": ..., "residual_mm": ..., ...}}
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from ..errors import CalibrationError
from ..oneshot.procam import ProcamCalibration, ProcamError, from_fields
from ..oneshot.single import transform

SECTION = "colour_head"
MAX_TRANSLATION_MM = 1e5  # 100 m: a head further than this from the laser is a wrong unit, not a station


class ColourRigError(CalibrationError):
    """The calibration's colour-head section is missing or malformed; the message names the field."""


@dataclass
class ColourRig:
    """The head's procam calibration and its pose in the laser head's map frame."""

    procam: ProcamCalibration
    rotation: np.ndarray  # 3x3, proper rotation
    translation: np.ndarray  # (3,) mm
    mm_per_count_y: float  # belt travel along map y per count (the laser calibration's)
    quality: dict = field(default_factory=dict)

    def __post_init__(self):
        self.rotation = np.asarray(self.rotation, np.float64).reshape(3, 3)
        self.translation = np.asarray(self.translation, np.float64).reshape(3)
        check_rotation(self.rotation, f"'{SECTION}.rotation'")
        if not np.all(np.isfinite(self.translation)) or np.abs(self.translation).max() > MAX_TRANSLATION_MM:
            raise ColourRigError(f"'{SECTION}.translation' must be 3 finite numbers within {MAX_TRANSLATION_MM:g} mm, "
                                 f"got {self.translation.tolist()}")
        if not (math.isfinite(self.mm_per_count_y) and self.mm_per_count_y > 0):
            raise ColourRigError(f"the belt's travel per count along the map must be positive, got {self.mm_per_count_y}")
        if self.camera_height_mm <= 0:
            raise ColourRigError(f"'{SECTION}' puts the head's camera {self.camera_height_mm:.1f} mm above the belt: it "
                                 f"must look down at the belt (re-run 'stripeline calibrate colour-rig')")

    # ---- geometry ----------------------------------------------------------------------------------------

    def map_pose(self, fire_count: float) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) with X_map = R X_cam + t at this count."""
        return self.rotation, self.translation + np.array([0.0, float(fire_count) * self.mm_per_count_y, 0.0])

    def to_map(self, points_cam: np.ndarray, fire_count: float) -> np.ndarray:
        R, t = self.map_pose(fire_count)
        return transform(points_cam, R, t)  # not `@`: OpenBLAS would take every core

    @property
    def belt_normal_cam(self) -> np.ndarray:
        return self.rotation[2]  # map z (up) in camera coordinates

    @property
    def camera_height_mm(self) -> float:
        return float(self.translation[2])

    def axis_y0(self) -> float:
        """Map y (at count 0) where the camera's optical axis meets the belt."""
        axis = self.rotation @ np.array([0.0, 0.0, 1.0])
        if axis[2] >= -1e-9:
            return float(self.translation[1])
        s = -self.translation[2] / axis[2]
        return float(self.translation[1] + s * axis[1])

    @property
    def offset_counts(self) -> float:
        """Counts from a part's centre under the laser line to its centre under the head's axis (the schedule)."""
        return -self.axis_y0() / self.mm_per_count_y

    # ---- file ----------------------------------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {"procam": procam_fields(self.procam), "rotation": self.rotation.tolist(),
                "translation": [float(v) for v in self.translation], "quality": dict(self.quality)}

    @classmethod
    def from_dict(cls, data, mm_per_count_y: float, source: str = "calibration") -> "ColourRig":
        where = f"{source}: '{SECTION}'"
        if not isinstance(data, dict):
            raise ColourRigError(f"{where} must be an object with 'procam', 'rotation' and 'translation', got {_show(data)}")
        missing = [k for k in ("procam", "rotation", "translation") if k not in data]
        if missing:
            raise ColourRigError(f"{where} lacks {', '.join(repr(m) for m in missing)}; run 'stripeline calibrate colour-rig'")
        unknown = sorted(set(data) - {"procam", "rotation", "translation", "quality"})
        if unknown:
            raise ColourRigError(f"{where} has unknown field(s) {unknown} (known: procam, rotation, translation, quality)")
        R = _numbers(data["rotation"], (3, 3), f"{source}: '{SECTION}.rotation'", "a 3x3 matrix of numbers")
        t = _numbers(data["translation"], (3,), f"{source}: '{SECTION}.translation'", "a list of 3 numbers (mm)")
        if not isinstance(data["procam"], dict):
            raise ColourRigError(f"{where}.procam must be an object (the procam calibration's fields)")
        try:
            procam = from_fields(flatten(data["procam"]), f"{source}: '{SECTION}.procam'")
        except ProcamError as e:
            raise ColourRigError(str(e)) from None
        quality = data.get("quality", {})
        if not isinstance(quality, dict):
            raise ColourRigError(f"{where}.quality must be an object, got {_show(quality)}")
        try:
            return cls(procam, R, t, mm_per_count_y, dict(quality))
        except ColourRigError as e:
            raise ColourRigError(f"{source}: {e}") from None

    @classmethod
    def from_calibration(cls, calibration, source: str = "calibration") -> "ColourRig | None":
        """The head's rig from a loaded laser calibration (stripeline.edge.calibration.Calibration; None when it
        has no colour head)."""
        data = calibration.extras.get(SECTION)
        if data is None:
            return None
        return cls.from_dict(data, belt_travel_y(calibration), source)


def procam_fields(procam: ProcamCalibration) -> dict:
    """The procam calibration as the flat fields its readers take (cam_K, cam_dist, cam_size, proj_..., R, T)."""
    out = {}
    for pre, dev in (("cam", procam.camera), ("proj", procam.projector)):
        out |= {f"{pre}_K": dev.K.tolist(), f"{pre}_dist": [float(v) for v in dev.dist], f"{pre}_size": list(dev.size)}
    return out | {"R": procam.R.tolist(), "T": [float(v) for v in procam.T]}


def flatten(fields: dict) -> dict:
    """ProcamCalibration.to_dict()'s nested layout ({"camera": {K, dist, size}, ...}) as flat fields too."""
    out = {k: v for k, v in fields.items() if k not in ("camera", "projector", "report", "units", "format")}
    for pre, key in (("cam", "camera"), ("proj", "projector")):
        sub = fields.get(key)
        if isinstance(sub, dict):
            out |= {f"{pre}_{n}": sub[n] for n in ("K", "dist", "size") if n in sub}
    return out


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _numbers(value, shape: tuple, where: str, what: str) -> np.ndarray:
    """Nested lists of this shape holding finite JSON numbers (no bools, strings or 10**400), as floats."""
    def walk(v, depth):
        if depth == len(shape):
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise ColourRigError(f"{where} must be {what}, got {_show(value)}")
            try:
                f = float(v)
            except OverflowError:
                raise ColourRigError(f"{where} holds a number too large ({_show(value)})") from None
            if not math.isfinite(f):
                raise ColourRigError(f"{where} must hold finite numbers, got {_show(value)}")
            return f
        if not isinstance(v, (list, tuple)) or len(v) != shape[depth]:
            raise ColourRigError(f"{where} must be {what}, got {_show(value)}")
        return [walk(item, depth + 1) for item in v]

    return np.array(walk(value, 0), dtype=np.float64).reshape(shape)


def belt_travel_y(calibration) -> float:
    """The belt's travel along map y per count: the laser map's y_of_encoder slope (laser/geometry.py)."""
    R, _ = calibration.belt_frame()
    return float((R @ calibration.motion_per_count)[1])


def check_rotation(R: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(R)):
        raise ColourRigError(f"{what} must be finite")
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ColourRigError(f"{what} is not a rotation (orthonormal, determinant +1); re-run "
                             f"'stripeline calibrate colour-rig' or fix the file")

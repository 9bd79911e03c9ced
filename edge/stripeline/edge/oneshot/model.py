"""The 9-parameter device model of paper 000 (section 3.1) for cameras and the projector, and the 27-parameter rig."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import StripelineError
from ..files import read_json

# Order of the nine parameters, as in the paper's eq. (8) and (9).
PARAM_NAMES = ("x", "y", "z", "psi", "phi", "theta", "k1", "k2", "f")
DEVICE_NAMES = ("projector", "cam1", "cam2")
RIG_FORMAT = "stripeline-oneshot-rig/1"


class RigError(StripelineError):
    """A rig file (the 27 parameters and the sensor geometry) is missing, malformed or implausible."""


def rowmul(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """v @ m for many 3-vectors v (..., 3) and one 3x3 m, as one 2-D BLAS product.

    A stack (S, m, 3) @ (3, 3) goes through NumPy's slow batched path; flattened to (N, 3) it is one
    fast dot (about 20 times faster at the sizes the matcher uses).
    """
    v = np.ascontiguousarray(v, dtype=float)
    return np.dot(v.reshape(-1, 3), m).reshape(v.shape)


def rotation(psi: float, phi: float, theta: float) -> np.ndarray:
    """Eq. (6): R = Rz(theta) @ Rx(psi) @ Ry(phi); rotates device coordinates into world coordinates."""
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    cf, sf = math.cos(phi), math.sin(phi)
    rz = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    ry = np.array([[cf, 0.0, sf], [0.0, 1.0, 0.0], [-sf, 0.0, cf]])
    return rz @ rx @ ry


@dataclass(frozen=True)
class Device:
    """One camera or the projector: nine calibrated parameters plus the fixed sensor (or DMD) geometry.

    Pixel (nx, ny) maps to sensor millimetres by eq. (1)-(2) (y up, origin at the sensor centre); the
    radial distortion of eq. (4) gives undistorted sensor coordinates as a power series in the distorted
    ones, so back-projection is closed-form and projection inverts the series by Newton's method.  The
    sensor point sits at R @ (xu, yu, f) from the optical centre, behind the lens, and the ray of eq. (7)
    runs from it through the centre into the scene, along -R @ (xu, yu, f): the device looks along
    -R @ e_z (so the paper's Table 2 cameras face its origin) and, as on a physical sensor, the picture
    is turned by 180 degrees (a pixel right of centre sees towards the device's -x).  A world point in
    front of the device has a negative device z.
    """

    x: float
    y: float
    z: float
    psi: float
    phi: float
    theta: float
    k1: float
    k2: float
    f: float
    h_pixels: int = 1024  # H: pixels across
    v_pixels: int = 768  # V: pixels down
    width_mm: float = 6.4  # L: sensor width
    height_mm: float = 4.8  # W: sensor height
    R: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "R", rotation(self.psi, self.phi, self.theta))

    # -- parameters ---------------------------------------------------------------------------------
    @property
    def params(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in PARAM_NAMES], dtype=float)

    def with_params(self, p) -> "Device":
        return replace(self, **{n: float(v) for n, v in zip(PARAM_NAMES, p)})

    def with_size(self, h_pixels: int, v_pixels: int) -> "Device":
        """The same device read out at another pixel count (same sensor, so bigger or smaller pixels)."""
        return replace(self, h_pixels=int(h_pixels), v_pixels=int(v_pixels))

    @property
    def centre(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])

    @property
    def pixel_mm(self) -> tuple[float, float]:
        return self.width_mm / self.h_pixels, self.height_mm / self.v_pixels

    # -- pixel <-> sensor ---------------------------------------------------------------------------
    def pixel_to_sensor(self, nx, ny):
        """Eq. (1)-(2): pixel coordinates to distorted sensor millimetres."""
        xd = (np.asarray(nx, float) - self.h_pixels / 2) * (self.width_mm / self.h_pixels)
        yd = (self.v_pixels / 2 - np.asarray(ny, float)) * (self.height_mm / self.v_pixels)
        return xd, yd

    def sensor_to_pixel(self, xd, yd):
        nx = np.asarray(xd) * (self.h_pixels / self.width_mm) + self.h_pixels / 2
        ny = self.v_pixels / 2 - np.asarray(yd) * (self.v_pixels / self.height_mm)
        return nx, ny

    def undistort(self, xd, yd):
        """Eq. (4): undistorted sensor coordinates from distorted ones."""
        r2 = xd * xd + yd * yd
        s = 1.0 + r2 * (self.k1 + self.k2 * r2)
        return xd * s, yd * s

    def distort(self, xu, yu, iterations: int = 4):
        """Inverse of eq. (4) by Newton's method on the radius (vectorised; converges quadratically, so
        four steps reach ~1e-12 mm for lenses like the paper's, |k1 r^2| < 0.05)."""
        xu = np.asarray(xu, float)
        yu = np.asarray(yu, float)
        ru = np.hypot(xu, yu)
        rd = ru.copy()
        for _ in range(iterations):
            r2 = rd * rd
            g = rd * (1.0 + r2 * (self.k1 + self.k2 * r2)) - ru
            dg = 1.0 + r2 * (3.0 * self.k1 + 5.0 * self.k2 * r2)
            rd = rd - g / dg
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(ru > 0, rd / np.where(ru > 0, ru, 1.0), 1.0)
        return xu * s, yu * s

    # -- rays and projection ------------------------------------------------------------------------
    def rays(self, nx, ny):
        """Back-projection: unit world directions (..., 3) from the optical centre into the scene."""
        xd, yd = self.pixel_to_sensor(nx, ny)
        xu, yu = self.undistort(xd, yd)
        v = np.stack([xu, yu, np.full_like(xu, self.f)], axis=-1)
        d = -rowmul(v, self.R.T)  # the scene lies opposite the sensor point, through the centre
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def to_device(self, pts):
        """World points (..., 3) to device coordinates (z negative in front of the device)."""
        return rowmul(np.asarray(pts, float) - self.centre, self.R)

    def project_undistorted(self, pts):
        """World points to undistorted sensor mm (xu, yu) and the device depth (positive in front)."""
        pc = self.to_device(pts)
        depth = -pc[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            xu = self.f * pc[..., 0] / pc[..., 2]
            yu = self.f * pc[..., 1] / pc[..., 2]
        return xu, yu, depth

    def project(self, pts):
        """World points (..., 3) to pixel coordinates (nx, ny); points behind the device give NaN."""
        xu, yu, depth = self.project_undistorted(pts)
        xd, yd = self.distort(xu, yu)
        nx, ny = self.sensor_to_pixel(xd, yd)
        bad = ~(depth > 0)
        if np.any(bad):
            nx = np.where(bad, np.nan, nx)
            ny = np.where(bad, np.nan, ny)
        return nx, ny

    def to_dict(self) -> dict:
        d = {n: getattr(self, n) for n in PARAM_NAMES}
        d["sensor"] = {"h_pixels": self.h_pixels, "v_pixels": self.v_pixels,
                       "width_mm": self.width_mm, "height_mm": self.height_mm}
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str) -> "Device":
        if not isinstance(d, dict):
            raise RigError(f"{where}: expected an object with {', '.join(PARAM_NAMES)} and 'sensor'")
        missing = [n for n in PARAM_NAMES if n not in d]
        if missing:
            raise RigError(f"{where}: missing parameter(s) {', '.join(missing)}; give all nine of {PARAM_NAMES}")
        try:
            vals = {n: float(d[n]) for n in PARAM_NAMES}
        except (TypeError, ValueError):
            raise RigError(f"{where}: every parameter must be a number") from None
        s = d.get("sensor")
        if not isinstance(s, dict) or not {"h_pixels", "v_pixels", "width_mm", "height_mm"} <= set(s):
            raise RigError(f"{where}.sensor: give h_pixels, v_pixels, width_mm, height_mm")
        dev = cls(**vals, h_pixels=int(s["h_pixels"]), v_pixels=int(s["v_pixels"]),
                  width_mm=float(s["width_mm"]), height_mm=float(s["height_mm"]))
        if not all(math.isfinite(v) for v in vals.values()):
            raise RigError(f"{where}: parameters must be finite")
        if dev.f <= 0 or dev.width_mm <= 0 or dev.height_mm <= 0 or dev.h_pixels < 2 or dev.v_pixels < 2:
            raise RigError(f"{where}: focal length, sensor size and pixel counts must be positive")
        return dev


@dataclass(frozen=True)
class Rig:
    """One projector and two cameras: the paper's 27 parameters (plus sensor sizes, plus the fit's report)."""

    projector: Device
    cam1: Device
    cam2: Device
    report: dict = field(default_factory=dict, compare=False)

    def devices(self):
        return (self.projector, self.cam1, self.cam2)

    @property
    def params(self) -> np.ndarray:
        return np.concatenate([d.params for d in self.devices()])

    def with_params(self, p) -> "Rig":
        p = np.asarray(p, float)
        return Rig(self.projector.with_params(p[0:9]), self.cam1.with_params(p[9:18]),
                   self.cam2.with_params(p[18:27]), self.report)

    def with_camera_size(self, h_pixels: int, v_pixels: int) -> "Rig":
        return Rig(self.projector, self.cam1.with_size(h_pixels, v_pixels),
                   self.cam2.with_size(h_pixels, v_pixels), self.report)

    def to_dict(self) -> dict:
        d = {"format": RIG_FORMAT, "units": "mm, rad"}
        for name, dev in zip(DEVICE_NAMES, self.devices()):
            d[name] = dev.to_dict()
        if self.report:
            d["report"] = self.report
        return d

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_dict(cls, d: dict, where: str = "rig") -> "Rig":
        if not isinstance(d, dict):
            raise RigError(f"{where}: expected a JSON object with projector, cam1, cam2")
        if d.get("format", RIG_FORMAT) != RIG_FORMAT:
            raise RigError(f"{where}: format is {d.get('format')!r}, expected {RIG_FORMAT!r}")
        devs = []
        for name in DEVICE_NAMES:
            if name not in d:
                raise RigError(f"{where}: missing '{name}' (a rig has projector, cam1 and cam2)")
            devs.append(Device.from_dict(d[name], f"{where}.{name}"))
        return cls(*devs, report=d.get("report") or {})

    @classmethod
    def load(cls, path) -> "Rig":
        p = Path(path)
        return cls.from_dict(read_json(p, RigError, "JSON rig file", "make one with `stripeline oneshot calibrate`",
                                       schema="rig"), str(p))


def nominal_rig() -> Rig:
    """A rig like the paper's (Table 2), made self-consistent: the projector's centre pixel hits the origin.

    The projector's DMD is taken as 14.0 x 10.5 mm (a 0.7-inch XGA DMD; the paper does not give it); the
    cameras are the paper's 1024 x 768 sensors with 6.25 um cells.
    """
    psi_p = math.atan2(280.0, 924.35)
    proj = Device(0.0, -280.0, 924.35, psi_p, 0.0, 0.0, -0.000114, 0.000003, 25.938,
                  1024, 768, 14.0, 10.5)
    cam1 = Device(866.84, -25.918, 864.72, 0.0045, 0.8115, -0.0127, 0.000971, -0.000054, 16.252)
    cam2 = Device(457.72, -19.068, 862.46, -0.0193, 0.4931, -0.0436, 0.001761, -0.000089, 12.228)
    return Rig(proj, cam1, cam2)

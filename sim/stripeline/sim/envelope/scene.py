"""Seeded random envelope scenes: the station's rig, belt and camera, and analytic parts with their true measurements.

Frames used here (all mm):
- world W: fixed to the station; the belt surface is z = 0 (z up), the belt carries material towards -y,
  the light sheet meets the belt along the x axis (y = 0) and leans towards -y by `sheet_deg` from the
  vertical, the camera centre is at (0, camera_y_mm, camera_height_mm).
- part frame P: fixed to the belt; a belt point at P = (x, y, z) is at W = (x, y - s, z) when the belt has
  travelled s mm. So P's y is the travel at which a belt-level point crosses the sheet's foot, the same
  convention as the pipeline's map frame (heightmap.json: "a belt point at y = Y passed under the laser
  when the belt had travelled Y mm"). With the camera centre above x = 0 and the sheet's foot on y = 0,
  P coincides with the map frame up to the encoder's rounding (the map places a frame at encoder *
  mm_per_count, the belt really was at s, between 0 and one count further).

Parts are convex solids (vertical walls, a planar or spherical top) given as constraints, so a ray's
entry and exit are exact (render.py) and the true measurements are closed-form:
- footprint_mm2: the area where the top stands higher than RIM_MM above the belt (the pipeline's
  segmentation grows a part over cells above its recipe's edge_mm, 0.25 mm); only the cap, whose top
  falls to the belt, loses a thin ring by it;
- volume_mm3: the material over that footprint; max_height_mm: the top's highest point;
- top_range_mm: the top's range over the footprint (for a planar top the plane's, at the true rim);
- cls: the default recipe's class for that range; border_mm: its distance to the nearest class border.
"""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources

import numpy as np

MM_PER_COUNT = math.pi * 30.0 / 500.0  # 30 mm roller, 500 counts per revolution
RIM_MM = 0.25  # the default recipe's segmentation edge_mm: the footprint is where the top stands above it
KINDS = ("cylinder", "box", "wedge", "dome", "cap")
PLANAR = ("cylinder", "box", "wedge")


@functools.lru_cache(maxsize=1)
def class_borders() -> tuple[list[float], list[tuple[str, float, float]]]:
    """The default recipe's classes by top_range_mm: (sorted borders, [(name, min, max)]).

    Read from the recipe file itself (its one home), not through the pipeline's recipe code.
    """
    text = (resources.files("stripeline.edge.parts") / "default_recipe.toml").read_text()
    classes = []
    for rule in tomllib.loads(text).get("class", []):
        bound = rule.get("top_range_mm")
        if isinstance(bound, dict):
            classes.append((str(rule["name"]), float(bound.get("min", -math.inf)), float(bound.get("max", math.inf))))
    borders = sorted({b for _, lo, hi in classes for b in (lo, hi) if math.isfinite(b)})
    return borders, classes


def classify(top_range: float, classes) -> str:
    for name, lo, hi in classes:
        if lo <= top_range < hi:
            return name
    return "unknown"


@dataclass
class EnvelopePart:
    """One part in the part frame P. Planar tops: height_mm at the centre, rising by tan(tilt) along azimuth."""

    kind: str
    x_mm: float
    y_mm: float
    radius_mm: float = 0.0  # cylinder, dome, cap
    width_mm: float = 0.0  # box, wedge: along the rotated x axis
    length_mm: float = 0.0  # box, wedge: along the rotated y axis (a wedge rises along it)
    angle_deg: float = 0.0  # box, wedge: rotation of the rectangle about z, from +x towards +y
    height_mm: float = 0.0  # planar tops: height at the centre; dome: wall height; cap: apex height
    tilt_deg: float = 0.0  # planar tops
    azimuth_deg: float = 0.0  # planar tops: direction of steepest ascent, from +x towards +y
    cap_mm: float = 0.0  # dome: height of its spherical cap above the wall
    albedo: float = 0.1
    specular: float = 0.0  # share of the light reflected as a mirror (a second stripe where it lands)

    # ---- geometry ----------------------------------------------------------------------------

    @property
    def planar(self) -> bool:
        return self.kind in PLANAR

    def gradient(self) -> np.ndarray:
        t = math.tan(math.radians(self.tilt_deg))
        a = math.radians(self.azimuth_deg)
        return np.array([t * math.cos(a), t * math.sin(a)])

    def corners(self) -> np.ndarray:
        """Rectangle corners (4, 2) in P (box, wedge)."""
        a = math.radians(self.angle_deg)
        u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
        hw, hl = self.width_mm / 2, self.length_mm / 2
        c = np.array([self.x_mm, self.y_mm])
        return np.array([c + su * hw * u + sv * hl * v for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])

    def sphere(self) -> tuple[float, float]:
        """(sphere radius, z of its centre) of a dome's or cap's top."""
        r = self.radius_mm
        if self.kind == "dome":
            h, base = self.cap_mm, self.height_mm
        else:
            h, base = self.height_mm, 0.0
        rho = (r * r + h * h) / (2 * h)
        return rho, base + h - rho

    def bounds(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) of the footprint in P."""
        if self.kind in ("box", "wedge"):
            c = self.corners()
            return float(c[:, 0].min()), float(c[:, 0].max()), float(c[:, 1].min()), float(c[:, 1].max())
        r = self.radius_mm
        return self.x_mm - r, self.x_mm + r, self.y_mm - r, self.y_mm + r

    def inside(self, x, y) -> np.ndarray:
        """Whether P points (x, y) lie on the part's base (walls included)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        if self.kind in ("box", "wedge"):
            a = math.radians(self.angle_deg)
            dx, dy = x - self.x_mm, y - self.y_mm
            u = dx * math.cos(a) + dy * math.sin(a)
            v = -dx * math.sin(a) + dy * math.cos(a)
            return (np.abs(u) <= self.width_mm / 2) & (np.abs(v) <= self.length_mm / 2)
        return (x - self.x_mm) ** 2 + (y - self.y_mm) ** 2 <= self.radius_mm ** 2

    def top(self, x, y) -> np.ndarray:
        """Height of the top above the belt at P points (x, y), wherever the part stands (0 elsewhere)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        if self.planar:
            g = self.gradient()
            z = self.height_mm + g[0] * (x - self.x_mm) + g[1] * (y - self.y_mm)
        else:
            rho, zc = self.sphere()
            r2 = (x - self.x_mm) ** 2 + (y - self.y_mm) ** 2
            z = zc + np.sqrt(np.clip(rho * rho - r2, 0.0, None))
        return np.where(self.inside(x, y), np.clip(z, 0.0, None), 0.0)

    # ---- truth -------------------------------------------------------------------------------

    def truth(self, classes) -> dict:
        """The exact measurements (see the module docstring for the definitions)."""
        r = self.radius_mm
        if self.kind == "cylinder":
            slope = math.tan(math.radians(self.tilt_deg)) * r
            top_max, top_min = self.height_mm + slope, self.height_mm - slope
            footprint = math.pi * r * r
            volume = footprint * self.height_mm  # a plane's mean over a disc is its value at the centre
        elif self.kind in ("box", "wedge"):
            c = self.corners()
            z = self.top(c[:, 0] * (1 - 1e-12) + self.x_mm * 1e-12, c[:, 1] * (1 - 1e-12) + self.y_mm * 1e-12)
            top_max, top_min = float(z.max()), float(z.min())
            footprint = self.width_mm * self.length_mm
            volume = footprint * self.height_mm
        elif self.kind == "dome":
            rho, _ = self.sphere()
            h = self.cap_mm
            top_max, top_min = self.height_mm + h, self.height_mm
            footprint = math.pi * r * r
            volume = footprint * self.height_mm + math.pi * h * h * (3 * rho - h) / 3
        else:  # cap: the footprint ends where the top falls to RIM_MM
            rho, zc = self.sphere()
            h = self.height_mm - RIM_MM  # the cap above the rim plane
            r_rim = math.sqrt(rho * rho - (RIM_MM - zc) ** 2)
            top_max, top_min = self.height_mm, RIM_MM
            footprint = math.pi * r_rim * r_rim
            volume = math.pi * h * h * (3 * rho - h) / 3 + RIM_MM * footprint
        top_range = top_max - top_min
        borders = [b for _, lo, hi in classes for b in (lo, hi) if math.isfinite(b)]
        return {
            "kind": self.kind,
            "planar_top": self.planar,
            "max_height_mm": float(top_max),
            "mean_height_mm": float(volume / footprint),
            "top_range_mm": float(top_range),
            "slope_deg": float(self.tilt_deg) if self.planar else None,
            "volume_mm3": float(volume),
            "footprint_mm2": float(footprint),
            "centroid_mm": [float(self.x_mm), float(self.y_mm)],
            "bounds_mm": [float(v) for v in self.bounds()],
            "class": classify(top_range, classes),
            "border_mm": float(min(abs(top_range - b) for b in borders)) if borders else math.inf,
            "rim_mm": RIM_MM,
            "spec": asdict(self),
        }


@dataclass
class EnvelopeScene:
    """A whole scan to render: rig, lens, belt, camera, light and parts (all drawn from `seed`)."""

    seed: int
    parts: list[EnvelopePart]
    # rig (world frame W, see the module docstring)
    image_size: tuple[int, int] = (752, 480)
    camera_height_mm: float = 360.0
    camera_y_mm: float = -25.0
    mm_per_px: float = 0.21  # at the belt
    camera_tilt_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rotations about the camera's x, y, z
    principal_offset_px: tuple[float, float] = (0.0, 0.0)
    dist_coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    sheet_deg: float = 40.0  # light sheet's angle to the vertical (the camera's axis, but for the tilt)
    source_mm: float = 350.0  # line generator's distance from the sheet's foot on the belt, along the sheet
    sheet_sigma_mm: float = 0.24  # Gaussian thickness of the sheet
    psf_px: float = 0.8  # lens blur (Gaussian sigma)
    # belt
    mm_per_count: float = MM_PER_COUNT
    speed_mm_s: float = 45.0
    wobble: float = 0.3  # +- share of the speed
    wobble_hz: tuple[float, float] = (0.4, 1.1)
    wobble_phase: tuple[float, float] = (0.0, 0.0)
    start_mm: float = 0.0  # belt travel at the first frame
    end_mm: float = 100.0  # last travel a frame is taken at
    # camera
    fps: float = 81.0
    noise_dn: float = 2.5
    ambient_dn: float = 12.0
    fpn_dn: float = 1.5  # column fixed-pattern offsets (sigma)
    speckle: float = 0.35  # speckle contrast on the stripe (sigma / mean)
    laser_dn: float = 400.0  # stripe peak on a flat belt-level surface of albedo 1 (before clipping)
    belt_albedo: float = 0.1
    extras: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["parts"] = [asdict(p) for p in self.parts]
        return out

    def truth(self) -> dict:
        _, classes = class_borders()
        parts = sorted(self.parts, key=lambda p: p.bounds()[2])
        return {"parts": [dict(id=i + 1, **p.truth(classes)) for i, p in enumerate(parts)]}

    def height(self, x, y) -> np.ndarray:
        """True height above the belt at P (= map) points (x, y): the tallest part there, 0 on the belt."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        out = np.zeros(np.broadcast(x, y).shape)
        for part in self.parts:
            out = np.maximum(out, part.top(x, y))
        return out


# ---- the random generator ------------------------------------------------------------------

TILT_MAX_DEG = 1.0  # the camera's tilt about its x and y axes (a slightly tilted camera)


def x_field(z_mm: float, scene_defaults=None) -> float:
    """How far from x = 0 a part reaching z_mm may extend and stay in view: the half-width of the view at that
    height, less what the camera's tilt and principal point may shift it, less 3 mm."""
    d = scene_defaults or EnvelopeScene(seed=0, parts=[])
    half_at_belt = d.image_size[0] / 2 * d.mm_per_px - 4 * d.mm_per_px
    shift = d.camera_height_mm * math.tan(math.radians(TILT_MAX_DEG))
    return (half_at_belt - shift) * (d.camera_height_mm - z_mm) / d.camera_height_mm - 3.0


BORDER_SHARE = 0.4  # share of parts whose top range is drawn within BORDER_BAND_MM of a class border
BORDER_BAND_MM = 1.0


def _random_part(rng: np.random.Generator, kind: str, borders) -> EnvelopePart:
    near_border = rng.random() < BORDER_SHARE and kind in PLANAR
    albedo = float(rng.uniform(0.06, 0.15)) if rng.random() < 0.6 else float(rng.uniform(0.35, 0.7))
    specular = float(rng.uniform(0.3, 0.6)) if (kind in PLANAR and rng.random() < 0.15) else 0.0
    common = dict(x_mm=0.0, y_mm=0.0, albedo=albedo, specular=specular)
    if kind in ("dome", "cap"):
        r = float(rng.uniform(10.0, 27.0))
        for _ in range(100):
            if kind == "cap":
                h = float(rng.uniform(5.0, min(r, 30.0)))
                part = EnvelopePart(kind, radius_mm=r, height_mm=h, **common)
            else:
                cap = float(rng.uniform(2.0, min(r, 20.0)))
                wall_max = min(r * r / cap - cap, 40.0)  # the sphere's lower half stays under the belt
                if wall_max < 3.0:
                    continue
                part = EnvelopePart(kind, radius_mm=r, height_mm=float(rng.uniform(3.0, wall_max)), cap_mm=cap, **common)
            # curved tops keep clear of the class borders: their range is a robust statistic in the pipeline
            t = part.truth(class_borders()[1])
            if t["border_mm"] >= 1.5 and t["max_height_mm"] >= 5.0:
                return part
        return EnvelopePart("cap", radius_mm=r, height_mm=8.0, **common)
    if kind == "cylinder":
        r = float(rng.uniform(7.5, 30.0))
        extent = 2 * r  # the top's range is extent * tan(tilt) along the azimuth
        shape = dict(radius_mm=r)
    else:
        w, l = float(rng.uniform(15.0, 60.0)), float(rng.uniform(15.0, 60.0))
        shape = dict(width_mm=w, length_mm=l, angle_deg=float(rng.uniform(0.0, 180.0)))
    azimuth = float(rng.uniform(0.0, 360.0))
    if kind == "wedge":
        azimuth = shape["angle_deg"] + 90.0 + (180.0 if rng.random() < 0.5 else 0.0)  # rises along its length
    for _ in range(200):
        if near_border:
            target = float(rng.choice(borders)) + float(rng.uniform(-BORDER_BAND_MM, BORDER_BAND_MM))
            tilt = None
        else:
            tilt = float(rng.uniform(0.0, 35.0)) if rng.random() < 0.85 else 0.0
            target = None
        part = EnvelopePart(kind, tilt_deg=0.0, azimuth_deg=azimuth, **shape, **common)
        if kind == "cylinder":
            extent = 2 * shape["radius_mm"]
        else:
            g = np.array([math.cos(math.radians(azimuth)), math.sin(math.radians(azimuth))])
            c = part.corners() - np.array([part.x_mm, part.y_mm])
            proj = c @ g
            extent = float(proj.max() - proj.min())
        if target is not None:
            tilt = math.degrees(math.atan(max(target, 0.0) / extent))
            if tilt > 35.0:
                continue
        rise = extent * math.tan(math.radians(tilt))
        low = float(rng.uniform(2.5, 6.0)) if kind == "wedge" else float(rng.uniform(3.0, 60.0 - rise)) if rise < 57.0 else None
        if low is None:
            continue
        centre = low + rise / 2
        if centre + rise / 2 > 60.0 or low < 2.5:
            continue
        part.tilt_deg, part.height_mm = tilt, centre
        if part.truth(class_borders()[1])["max_height_mm"] >= 5.0:
            return part
    return EnvelopePart(kind, tilt_deg=0.0, height_mm=10.0, azimuth_deg=0.0, **shape, **common)


def _place(rng: np.random.Generator, parts: list[EnvelopePart], start_y: float, tallest: float) -> list[EnvelopePart]:
    """Place 1 or 2 parts in P without overlap, in view: side by side across the belt if they fit, else one after
    the other with the first one's laser shadow and a few mm of belt between them."""
    limit = x_field(tallest)
    widths = [p.bounds()[1] - p.bounds()[0] for p in parts]
    lengths = [p.bounds()[3] - p.bounds()[2] for p in parts]

    def across(part, width):
        part.x_mm = float(rng.uniform(-limit + width / 2, limit - width / 2)) if width / 2 < limit else 0.0

    gap = float(rng.uniform(6.0, 12.0))
    if len(parts) == 1:
        across(parts[0], widths[0])
        parts[0].y_mm = start_y + lengths[0] / 2
        return parts
    a, b = parts
    if sum(widths) + gap <= 2 * limit:
        left = -limit + float(rng.uniform(0, 2 * limit - (sum(widths) + gap)))
        a.x_mm, b.x_mm = left + widths[0] / 2, left + widths[0] + gap + widths[1] / 2
        a.y_mm = start_y + lengths[0] / 2 + float(rng.uniform(0, 10))
        b.y_mm = start_y + lengths[1] / 2 + float(rng.uniform(0, 10))
    else:
        across(a, widths[0])
        across(b, widths[1])
        a.y_mm = start_y + lengths[0] / 2
        shadow = tallest * math.tan(math.radians(40.0))
        b.y_mm = a.y_mm + lengths[0] / 2 + shadow + gap + lengths[1] / 2
    return parts


def random_scene(seed: int, *, parts: int | None = None, short: bool = True) -> EnvelopeScene:
    """A random scene of the envelope a real station sees, reproducible from `seed`.

    parts: 1 or 2 (default: drawn). short: keep the scan short for the tests (frames at least 0.25 mm of
    belt apart on average: the belt's speed and the camera's rate are drawn together), else the whole
    envelope (10-60 mm/s at 40-120 fps, down to 0.08 mm a frame).
    """
    if parts is not None and parts not in (1, 2):
        raise ValueError(f"parts must be 1 or 2, got {parts!r}")
    rng = np.random.default_rng([int(seed), 0xE7E])
    borders, _ = class_borders()
    n = parts if parts is not None else (1 if rng.random() < 0.5 else 2)
    kinds = [str(rng.choice(KINDS, p=[0.3, 0.2, 0.2, 0.15, 0.15])) for _ in range(n)]
    chosen = [_random_part(rng, k, borders) for k in kinds]
    start_y = 20.0
    tallest = max(p.truth(class_borders()[1])["max_height_mm"] for p in chosen)
    chosen = _place(rng, chosen, start_y, tallest)

    fps = float(rng.uniform(40.0, 120.0))
    lo_speed = max(10.0, 0.25 * fps) if short else 10.0
    speed = float(rng.uniform(lo_speed, 60.0))
    y_first = min(p.bounds()[2] for p in chosen)
    y_last = max(p.bounds()[3] for p in chosen)
    sheet_deg = 40.0
    # from the leading edge a few mm before the sheet's foot to the trailing edge's top past the sheet
    start = y_first - 4.0
    end = y_last + tallest * math.tan(math.radians(sheet_deg)) + 4.0
    k1 = float(rng.uniform(-0.15, 0.08))
    scene = EnvelopeScene(
        seed=int(seed), parts=chosen,
        camera_tilt_deg=(float(rng.uniform(-TILT_MAX_DEG, TILT_MAX_DEG)), float(rng.uniform(-TILT_MAX_DEG, TILT_MAX_DEG)),
                         float(rng.uniform(-1.0, 1.0))),
        principal_offset_px=(float(rng.uniform(-4, 4)), float(rng.uniform(-4, 4))),
        dist_coeffs=(k1, float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-5e-4, 5e-4)), float(rng.uniform(-5e-4, 5e-4)), 0.0),
        sheet_deg=sheet_deg, source_mm=float(rng.uniform(300.0, 420.0)),
        sheet_sigma_mm=float(rng.uniform(0.16, 0.32)), psf_px=float(rng.uniform(0.7, 0.9)),
        speed_mm_s=speed, wobble=float(rng.uniform(0.0, 0.3)),
        wobble_hz=(float(rng.uniform(0.2, 0.8)), float(rng.uniform(0.8, 2.0))),
        wobble_phase=(float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, 2 * math.pi))),
        start_mm=start, end_mm=end,
        fps=fps, noise_dn=float(rng.uniform(0.5, 3.0)), ambient_dn=float(rng.uniform(0.0, 30.0)),
        fpn_dn=float(rng.uniform(0.3, 2.5)), speckle=float(rng.uniform(0.15, 0.5)),
        belt_albedo=float(rng.uniform(0.06, 0.12)),
    )
    # Exposure set for the black belt (its stripe peaks at 40-100 DN); grey parts may clip at 255, but never
    # by more than 2.5x (a real station would shorten the exposure).
    brightest = max(p.albedo for p in chosen)
    scene.laser_dn = min(float(rng.uniform(40.0, 100.0)) / scene.belt_albedo, 640.0 / brightest)
    return scene

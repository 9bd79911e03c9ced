"""Parts on the belt for the laser renderer: convex solids with exact ray intersection and ground truth.

Every shape is an intersection of convex constraints (half-spaces, a vertical cylinder, a sphere), so a
ray's entry point is the largest of the constraints' entry parameters (the slab method, generalised).
Coordinates are the belt-fixed map frame of stripeline.edge.laser.geometry (x across, y along, z up, mm).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from stripeline.edge.parts.recipe import Bound, Recipe

KINDS = ("cylinder", "box", "dome")


def _default_classes() -> tuple[tuple[str, Bound], ...]:
    """(name, top_range_mm bound) of the default recipe's classes, which are cut on top_range_mm alone."""
    recipe = Recipe.default()
    if any(set(c.bounds) != {"top_range_mm"} for c in recipe.classes):
        raise ValueError(f"{recipe.source}: the renderer's truth needs classes bounded by top_range_mm alone")
    return tuple((c.name, c.bounds["top_range_mm"]) for c in recipe.classes)


# The default recipe is the home of the classes (paper 001's three cylinders: flat < 3 <= low-slope <
# 15 <= steep-slope by top_range_mm); a part's true class is the recipe's class for its true top spread.
_CLASSES = _default_classes()
FLAT_BELOW_MM = dict(_CLASSES)["flat"].maximum
STEEP_FROM_MM = dict(_CLASSES)["steep-slope"].minimum


def class_for_top_range(top_range_mm: float) -> str:
    """The default recipe's class for a top spread (first class whose bound holds, as the rules take them)."""
    for name, bound in _CLASSES:
        if bound.holds(top_range_mm):
            return name
    raise ValueError(f"top spread {top_range_mm} mm is in no class of the default recipe")


@dataclass(frozen=True)
class PartSpec:
    """One part: shape kind, dimensions (mm, degrees) and its place on the belt (centre, map frame).

    cylinder: radius_mm, height_mm (top height at the centre), slope_deg / slope_dir_deg (tilt of a planar top)
    box:      width_mm (x), length_mm (y), height_mm, slope_deg / slope_dir_deg, angle_deg (turn about z)
    dome:     radius_mm (base), height_mm (spherical cap)
    """

    kind: str
    x_mm: float
    y_mm: float
    height_mm: float
    radius_mm: float = 0.0
    width_mm: float = 0.0
    length_mm: float = 0.0
    slope_deg: float = 0.0
    slope_dir_deg: float = 0.0
    angle_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"part kind must be one of {KINDS}, got {self.kind!r}")
        if self.height_mm <= 0:
            raise ValueError("part height_mm must be positive")
        if self.kind in ("cylinder", "dome") and self.radius_mm <= 0:
            raise ValueError(f"a {self.kind} needs radius_mm > 0")
        if self.kind == "box" and (self.width_mm <= 0 or self.length_mm <= 0):
            raise ValueError("a box needs width_mm and length_mm > 0")
        if self.kind != "dome" and self.height_mm - self._top_half_range() <= 0.5:
            raise ValueError("the sloped top dips to the belt: lower slope_deg or raise height_mm")

    # ---- geometry ----------------------------------------------------------------------------

    @property
    def gradient(self) -> np.ndarray:
        """Gradient (dz/dx, dz/dy) of a planar top."""
        g = math.tan(math.radians(self.slope_deg))
        phi = math.radians(self.slope_dir_deg)
        return np.array([g * math.cos(phi), g * math.sin(phi)])

    def _box_axes(self):
        psi = math.radians(self.angle_deg)
        return np.array([math.cos(psi), math.sin(psi)]), np.array([-math.sin(psi), math.cos(psi)])

    def _top_half_range(self) -> float:
        g = self.gradient
        if self.kind == "cylinder":
            return self.radius_mm * float(np.linalg.norm(g))
        if self.kind == "box":
            u, v = self._box_axes()
            return abs(g @ u) * self.width_mm / 2 + abs(g @ v) * self.length_mm / 2
        return 0.0

    def _sphere(self):
        a, h = self.radius_mm, self.height_mm
        big_r = (a * a + h * h) / (2 * h)
        return np.array([self.x_mm, self.y_mm, h - big_r]), big_r

    def constraints(self):
        """Convex constraints: ('lin', a, b) for a.p <= b, ('disc', cx, cy, r), ('sphere', c, R)."""
        out = [("lin", np.array([0.0, 0.0, -1.0]), 0.0)]  # z >= 0
        if self.kind == "dome":
            c, big_r = self._sphere()
            out.append(("sphere", c, big_r))
            return out
        g = self.gradient
        # top plane z <= h + g.(p - centre)
        out.append(("lin", np.array([-g[0], -g[1], 1.0]), self.height_mm - g[0] * self.x_mm - g[1] * self.y_mm))
        if self.kind == "cylinder":
            out.append(("disc", self.x_mm, self.y_mm, self.radius_mm))
        else:
            u, v = self._box_axes()
            centre = np.array([self.x_mm, self.y_mm])
            for axis, half in ((u, self.width_mm / 2), (v, self.length_mm / 2)):
                a = np.array([axis[0], axis[1], 0.0])
                out.append(("lin", a, float(axis @ centre + half)))
                out.append(("lin", -a, float(-(axis @ centre) + half)))
        return out

    def ray_entry(self, origin: np.ndarray, direction: np.ndarray, t_min: float = 0.0):
        """Rays origin + t*direction (N, 3): (t_in, t_out, outward normal at entry (N, 3)); t_in=inf if missed."""
        n = len(origin)
        t_in = np.full(n, -np.inf)
        t_out = np.full(n, np.inf)
        normal = np.zeros((n, 3))
        for con in self.constraints():
            if con[0] == "lin":
                _, a, b = con
                ad = direction @ a
                slack = b - origin @ a
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = slack / ad
                enter = ad < 0
                leave = ad > 0
                c_in = np.where(enter, t, np.where(leave | (slack >= 0), -np.inf, np.inf))
                c_out = np.where(leave, t, np.where(enter | (slack >= 0), np.inf, -np.inf))
                c_normal = np.broadcast_to(a, (n, 3))
            else:
                if con[0] == "disc":
                    _, cx, cy, r = con
                    o = origin[:, :2] - np.array([cx, cy])
                    d = direction[:, :2]
                else:
                    _, c, r = con
                    o = origin - c
                    d = direction
                qa = np.einsum("ij,ij->i", d, d)
                qb = 2 * np.einsum("ij,ij->i", o, d)
                qc = np.einsum("ij,ij->i", o, o) - r * r
                disc = qb * qb - 4 * qa * qc
                ok = (disc >= 0) & (qa > 1e-15)
                root = np.sqrt(np.where(ok, disc, 0.0))
                with np.errstate(divide="ignore", invalid="ignore"):
                    t1 = (-qb - root) / (2 * qa)
                    t2 = (-qb + root) / (2 * qa)
                # a ray parallel to a cylinder's axis is inside for all t or never
                parallel_inside = (qa <= 1e-15) & (qc <= 0)
                c_in = np.where(ok, t1, np.where(parallel_inside, -np.inf, np.inf))
                c_out = np.where(ok, t2, np.where(parallel_inside, np.inf, -np.inf))
                p = origin + np.where(np.isfinite(c_in), c_in, 0.0)[:, None] * direction
                if con[0] == "disc":
                    c_normal = np.column_stack([p[:, 0] - con[1], p[:, 1] - con[2], np.zeros(n)])
                else:
                    c_normal = p - con[1]
            better = c_in > t_in
            normal = np.where(better[:, None], c_normal, normal)
            t_in = np.maximum(t_in, c_in)
            t_out = np.minimum(t_out, c_out)
        hit = (t_in <= t_out) & (t_out >= t_min)
        t_in = np.where(hit, np.maximum(t_in, t_min), np.inf)
        length = np.linalg.norm(normal, axis=1, keepdims=True)
        normal = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
        return t_in, t_out, normal

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Exact surface height at map (x, y); 0 off the part."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        dx, dy = x - self.x_mm, y - self.y_mm
        if self.kind == "dome":
            c, big_r = self._sphere()
            r2 = dx * dx + dy * dy
            inside = r2 <= self.radius_mm ** 2
            return np.where(inside, c[2] + np.sqrt(np.maximum(big_r * big_r - r2, 0.0)), 0.0)
        g = self.gradient
        top = self.height_mm + g[0] * dx + g[1] * dy
        if self.kind == "cylinder":
            inside = dx * dx + dy * dy <= self.radius_mm ** 2
        else:
            u, v = self._box_axes()
            inside = (np.abs(dx * u[0] + dy * u[1]) <= self.width_mm / 2) & (np.abs(dx * v[0] + dy * v[1]) <= self.length_mm / 2)
        return np.where(inside, top, 0.0)

    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the footprint."""
        if self.kind == "box":
            u, v = self._box_axes()
            ex = abs(u[0]) * self.width_mm / 2 + abs(v[0]) * self.length_mm / 2
            ey = abs(u[1]) * self.width_mm / 2 + abs(v[1]) * self.length_mm / 2
        else:
            ex = ey = self.radius_mm
        return self.x_mm - ex, self.x_mm + ex, self.y_mm - ey, self.y_mm + ey

    # ---- ground truth ------------------------------------------------------------------------

    def truth(self) -> dict:
        """The measurements the pipeline should find, computed from the shape (exact formulas)."""
        if self.kind == "dome":
            a, h = self.radius_mm, self.height_mm
            area = math.pi * a * a
            volume = math.pi * h * (3 * a * a + h * h) / 6
            max_h, top_range, slope = h, h, 0.0
        else:
            area = math.pi * self.radius_mm ** 2 if self.kind == "cylinder" else self.width_mm * self.length_mm
            volume = area * self.height_mm  # a planar top's mean over a centred footprint is its centre height
            half = self._top_half_range()
            max_h, top_range, slope = self.height_mm + half, 2 * half, self.slope_deg
        return {
            "spec": asdict(self),
            "class": class_for_top_range(top_range),
            "max_height_mm": max_h,
            "mean_height_mm": volume / area,
            "top_range_mm": top_range,
            "slope_deg": slope,
            "volume_mm3": volume,
            "footprint_mm2": area,
            "centroid_mm": [self.x_mm, self.y_mm],
        }


def height_field(parts, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Exact scene height (max over parts, 0 on the belt) at map coordinates."""
    out = np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)
    for part in parts:
        out = np.maximum(out, part.height_at(x, y))
    return out

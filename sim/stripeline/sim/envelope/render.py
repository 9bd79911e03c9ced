"""The physical laser-scan renderer of envelope scenes: rays from the line generator, shadows, occlusion, a real lens and camera.

It shares no geometry with the pipeline: every ray is traced here (exact entry/exit of convex solids),
points are projected by cv2.projectPoints (OpenCV's k1, k2, p1, p2, k3), and the belt and encoder are
modelled here. Per frame, at the belt's true travel at exposure:
- the sheet (Gaussian thickness: SUB_SHEETS parallel sheets, weighted) is a fan of rays from the line
  generator; each ray lights the first surface it meets (so laser shadow is automatic), and a specular
  part sends a share of it on as a mirror ray, lighting a second spot where that lands;
- a lit point counts only if the segment from it to the camera centre is free (camera occlusion, and a
  surface facing away is not seen);
- each ray's power times the albedo, times the share a Lambertian spot sends into the lens (cos of the
  view angle over the distance squared), is splatted at its sub-pixel image position with the lens blur;
  the ray density does the rest: light at grazing incidence is dim, and the stripe's width and the speed
  at which it sweeps each surface follow from the geometry;
- then speckle (multiplicative, gamma-distributed) on the stripe, ambient light with vignetting, column
  fixed-pattern offsets and read noise; clipped to 8 bits.
Not modelled: motion blur in the exposure, ambient images of the parts (the ambient is a smooth field),
inter-reflections other than the specular one, the mirror's own glint seen by the camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .scene import EnvelopeScene

SUB_SHEETS = np.linspace(-2.1, 2.1, 7)  # sheet offsets in units of its sigma
RAYS_PER_SHEET = 1100
X_REACH_MM = 96.0  # the fan covers |x| <= this at the belt (the view is about +-79 mm)
EPS = 1e-7
NOISE_BANK, NOISE_PAD = 4, 97  # read noise and speckle: fields drawn per scan, random window offsets into them


# ---- convex solids ---------------------------------------------------------------------------

@dataclass
class Solid:
    """A convex solid in the part frame: half-spaces n.p <= c, vertical cylinders and balls."""

    planes: list = field(default_factory=list)  # (n (3,), c)
    cylinders: list = field(default_factory=list)  # (cx, cy, r)
    balls: list = field(default_factory=list)  # (centre (3,), r)
    albedo: float = 0.1
    specular: float = 0.0
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius: float = 0.0  # bounding sphere, to skip rays that miss

    def interval(self, o: np.ndarray, d: np.ndarray, normals: bool = False):
        """(t_in, t_out[, outward normal at t_in]) of rays o + t d (o, d: (N, 3)) through the solid (t_in > t_out: missed).

        A convex solid is the intersection of its constraints, so a ray is inside it over the intersection of
        the t intervals each constraint allows; it enters where the last constraint starts to hold.
        """
        n = len(d)
        t_in = np.full(n, -np.inf)
        t_out = np.full(n, np.inf)
        nrm = np.zeros((n, 3)) if normals else None
        for normal, c in self.planes:
            den = d @ normal
            num = c - o @ normal
            with np.errstate(divide="ignore", invalid="ignore"):
                t = num / den
            entering = den < 0
            leaving = den > 0
            parallel_out = (den == 0) & (num < 0)
            upd = entering & (t > t_in)
            if normals:
                nrm[upd] = normal
            t_in = np.where(upd, t, t_in)
            t_out = np.where(leaving & (t < t_out), t, t_out)
            t_out = np.where(parallel_out, -np.inf, t_out)
        for cx, cy, r in self.cylinders:
            ox, oy = o[:, 0] - cx, o[:, 1] - cy
            dx, dy = d[:, 0], d[:, 1]
            a = dx * dx + dy * dy
            b = ox * dx + oy * dy
            cc = ox * ox + oy * oy - r * r
            t1, t2 = _roots(a, b, cc)
            upd = t1 > t_in
            if normals:
                px = ox + t1 * dx
                py = oy + t1 * dy
                nrm[upd] = np.column_stack([px, py, np.zeros(n)])[upd] / r
            t_in = np.where(upd, t1, t_in)
            t_out = np.minimum(t_out, t2)
        for centre, r in self.balls:
            oc = o - centre
            a = np.einsum("ij,ij->i", d, d)
            b = np.einsum("ij,ij->i", oc, d)
            cc = np.einsum("ij,ij->i", oc, oc) - r * r
            t1, t2 = _roots(a, b, cc)
            upd = t1 > t_in
            if normals:
                nrm[upd] = (oc + t1[:, None] * d)[upd] / r
            t_in = np.where(upd, t1, t_in)
            t_out = np.minimum(t_out, t2)
        return (t_in, t_out, nrm) if normals else (t_in, t_out)


def _roots(a, b, c):
    """Interval [t1, t2] where a t^2 + 2 b t + c <= 0 (a >= 0); empty as (inf, -inf), all t as (-inf, inf)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - a * c
        root = np.sqrt(np.clip(disc, 0.0, None))
        t1 = (-b - root) / a
        t2 = (-b + root) / a
    degenerate = a <= 1e-15
    inside = c <= 0
    t1 = np.where(degenerate, np.where(inside, -np.inf, np.inf), np.where(disc < 0, np.inf, t1))
    t2 = np.where(degenerate, np.where(inside, np.inf, -np.inf), np.where(disc < 0, -np.inf, t2))
    return t1, t2


def part_solid(part) -> Solid:
    """The convex solid of an EnvelopePart (see scene.py for the shapes)."""
    s = Solid(albedo=part.albedo, specular=part.specular)
    s.planes.append((np.array([0.0, 0.0, -1.0]), 0.0))  # z >= 0
    if part.kind in ("cylinder", "box", "wedge"):
        g = part.gradient()
        normal = np.array([-g[0], -g[1], 1.0])
        length = float(np.linalg.norm(normal))  # unit normals: the mirror ray needs them
        s.planes.append((normal / length, (part.height_mm - g[0] * part.x_mm - g[1] * part.y_mm) / length))
    if part.kind == "cylinder" or part.kind == "dome" or part.kind == "cap":
        s.cylinders.append((part.x_mm, part.y_mm, part.radius_mm))
    if part.kind in ("box", "wedge"):
        a = math.radians(part.angle_deg)
        u = np.array([math.cos(a), math.sin(a), 0.0])
        v = np.array([-math.sin(a), math.cos(a), 0.0])
        c = np.array([part.x_mm, part.y_mm, 0.0])
        for axis, half in ((u, part.width_mm / 2), (v, part.length_mm / 2)):
            s.planes.append((axis, float(axis @ c) + half))
            s.planes.append((-axis, float(-axis @ c) + half))
    if part.kind in ("dome", "cap"):
        rho, zc = part.sphere()
        s.balls.append((np.array([part.x_mm, part.y_mm, zc]), rho))
    lo, hi = _part_box(part)
    s.centre = (lo + hi) / 2
    s.radius = 0.5 * float(np.linalg.norm(hi - lo)) + 1.0
    return s


# ---- the rig ---------------------------------------------------------------------------------

@dataclass
class Rig:
    """Camera pose and lens, light sheet and line generator, in the world frame W (scene.py)."""

    rotation: np.ndarray  # world -> camera
    centre: np.ndarray  # camera centre in W
    camera_matrix: np.ndarray
    dist: np.ndarray
    sheet_normal: np.ndarray  # the sheet is {X : n.X = 0} in W
    source: np.ndarray  # the line generator in W
    rvec: np.ndarray
    tvec: np.ndarray

    @classmethod
    def of(cls, scene: EnvelopeScene) -> "Rig":
        base = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # looking down, image x along +x
        tilt, _ = cv2.Rodrigues(np.radians(np.asarray(scene.camera_tilt_deg, float)))
        rotation = tilt @ base
        centre = np.array([0.0, scene.camera_y_mm, scene.camera_height_mm])
        w, h = scene.image_size
        f = scene.camera_height_mm / scene.mm_per_px
        k = np.array([[f, 0.0, w / 2 + scene.principal_offset_px[0]], [0.0, f, h / 2 + scene.principal_offset_px[1]], [0, 0, 1.0]])
        th = math.radians(scene.sheet_deg)
        along = np.array([0.0, -math.sin(th), math.cos(th)])  # from the sheet's foot up to the generator
        normal = np.array([0.0, -math.cos(th), -math.sin(th)])
        rvec, _ = cv2.Rodrigues(rotation)
        return cls(rotation, centre, k, np.asarray(scene.dist_coeffs, float), normal, scene.source_mm * along,
                   rvec, -rotation @ centre)

    def project(self, points_w: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> pixels (N, 2) through the lens (cv2.projectPoints)."""
        if len(points_w) == 0:
            return np.zeros((0, 2))
        px, _ = cv2.projectPoints(np.ascontiguousarray(points_w, dtype=np.float64).reshape(-1, 1, 3),
                                  self.rvec, self.tvec, self.camera_matrix, self.dist)
        return px.reshape(-1, 2)

    def calibration(self, scene: EnvelopeScene) -> dict:
        """What a perfect `stripeline calibrate` writes for this rig (calibration.json, camera frame, mm)."""
        r = self.rotation
        up = r @ np.array([0.0, 0.0, 1.0])
        motion = r @ np.array([0.0, -1.0, 0.0]) * scene.mm_per_count
        return {
            "image_size": [int(scene.image_size[0]), int(scene.image_size[1])],
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": [float(v) for v in self.dist],
            "distortion_model": "brown",  # OpenCV's k1, k2, p1, p2, k3
            "laser_plane": {"normal": (r @ self.sheet_normal).tolist(), "d": float(-self.sheet_normal @ self.centre)},
            "belt_plane": {"normal": up.tolist(), "d": float(-self.centre[2])},
            "motion_per_count": motion.tolist(),
            "quality": {"source": "stripeline.sim.envelope (exact rig of the rendered scene)"},
        }


# ---- the belt --------------------------------------------------------------------------------

def belt_travel(scene: EnvelopeScene, t: np.ndarray) -> np.ndarray:
    """True belt travel (mm) at times t (s): nominal speed with a slow two-tone wobble of +-scene.wobble."""
    t = np.asarray(t, float)
    v, w = scene.speed_mm_s, scene.wobble
    (f1, f2), (p1, p2) = scene.wobble_hz, scene.wobble_phase
    # speed = v (1 + w (0.7 sin(2 pi f1 t + p1) + 0.3 sin(2 pi f2 t + p2))), integrated
    i1 = (np.cos(p1) - np.cos(2 * math.pi * f1 * t + p1)) / (2 * math.pi * f1)
    i2 = (np.cos(p2) - np.cos(2 * math.pi * f2 * t + p2)) / (2 * math.pi * f2)
    return scene.start_mm + v * (t + w * (0.7 * i1 + 0.3 * i2))


def frame_times(scene: EnvelopeScene, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Exposure times (s, free-running camera with a little jitter) and the true travel at each, up to end_mm."""
    slowest = scene.speed_mm_s * (1 - scene.wobble)
    n_max = int(math.ceil((scene.end_mm - scene.start_mm) / max(slowest, 1e-3) * scene.fps)) + 2
    t = np.arange(n_max) / scene.fps + rng.normal(0.0, 20e-6, n_max)
    t[0] = 0.0
    t = np.maximum.accumulate(t)
    s = belt_travel(scene, t)
    keep = s <= scene.end_mm
    return t[keep], s[keep]


# ---- the scan --------------------------------------------------------------------------------

@dataclass
class EnvelopeScan:
    """A rendered scan: frames, their (t_us, encoder) log, the exact calibration and the truth."""

    scene: EnvelopeScene
    frames: list
    records: list  # (t_us, encoder) per frame
    travel_mm: np.ndarray  # the belt's true travel at each exposure
    calibration: dict
    truth: dict
    rig: Rig

    def camera_to_part(self, points_cam: np.ndarray, encoder) -> np.ndarray:
        """Camera-frame points (N, 3) seen at `encoder` -> part-frame (= map-frame) points (N, 3).

        The belt is taken at encoder * mm_per_count (the position the count says, as the pipeline does).
        """
        pts = np.asarray(points_cam, float).reshape(-1, 3)
        world = pts @ self.rig.rotation + self.rig.centre  # rotation is world -> camera, orthonormal
        shift = np.asarray(encoder, float).reshape(-1) * self.scene.mm_per_count
        out = world.copy()
        out[:, 1] = world[:, 1] + shift
        return out

    def height_above_belt(self, points_cam: np.ndarray, encoder) -> np.ndarray:
        """True surface height above the belt (mm) under camera-frame points (N, 3) at encoder count(s)."""
        p = self.camera_to_part(points_cam, encoder)
        return self.scene.height(p[:, 0], p[:, 1])

    def height_at(self, x_mm, y_mm) -> np.ndarray:
        """True height above the belt at map-frame (x, y): the pipeline's heightmap cells compare to this."""
        return self.scene.height(x_mm, y_mm)


class Renderer:
    """Renders the frames of one scene (the rig, the solids, the fan and the empty belt's stripe are set up once).

    The belt is a plane moving in itself, so its lit line is the same in every frame: its image is made once,
    and per frame only the rays that pass near a part (on the way from the generator, or from their belt
    spot to the camera) are traced again; their belt light is taken out and what they really light put in.
    """

    def __init__(self, scene: EnvelopeScene) -> None:
        self.scene = scene
        self.rig = Rig.of(scene)
        self.solids = [part_solid(p) for p in scene.parts]
        self.boxes = [_part_box(p) for p in scene.parts]
        w, h = scene.image_size
        self.size = (h, w)
        # the fan: rays to evenly spaced points on the sheet's foot (a Powell lens spreads power evenly)
        n = RAYS_PER_SHEET
        foot = np.column_stack([np.linspace(-X_REACH_MM, X_REACH_MM, n), np.zeros(n), np.zeros(n)])
        d = foot - self.rig.source
        self.dirs = d / np.linalg.norm(d, axis=1, keepdims=True)
        offsets = SUB_SHEETS * scene.sheet_sigma_mm
        weights = np.exp(-0.5 * SUB_SHEETS ** 2)
        self.sheet_weights = weights / weights.sum()
        self.origins = np.array([self.rig.source + o * self.rig.sheet_normal for o in offsets])  # (K, 3), world
        # every sub-sheet's rays on the empty belt (world frame), their splat entries at unit power
        t_belt = -self.origins[:, None, 2] / self.dirs[None, :, 2]
        self.belt_hits = self.origins[:, None, :] + t_belt[..., None] * self.dirs[None]  # (K, N, 3)
        pixels = self.rig.project(self.belt_hits.reshape(-1, 3))
        up = np.tile([0.0, 0.0, 1.0], (len(pixels), 1))
        unit = np.repeat(self.sheet_weights, n) * self.view_factor(self.belt_hits.reshape(-1, 3), up, self.rig.centre)
        idx, wts = self._entries(pixels, unit)
        self.belt_idx = idx.reshape(len(offsets), n, -1)
        self.belt_wts = wts.reshape(len(offsets), n, -1)
        unit_image = np.bincount(idx.ravel(), wts.ravel(), minlength=h * w).reshape(h, w)
        cols = unit_image[:, w // 3: 2 * w // 3].max(axis=0)
        self.power = scene.laser_dn / max(float(np.median(cols)), 1e-12)
        self.belt_image = (unit_image * (self.power * scene.belt_albedo)).astype(np.float32)
        self.centre_hits = self.belt_hits[len(offsets) // 2]
        self.margin = 3.0 * scene.sheet_sigma_mm / math.cos(math.radians(scene.sheet_deg)) + 1.0

    def view_factor(self, points: np.ndarray, normals: np.ndarray, camera: np.ndarray) -> np.ndarray:
        """Share of a lit spot's diffuse light that reaches the lens: cos(view angle) / distance^2 (Lambert),
        relative to a belt spot straight under the camera."""
        to_camera = camera - points
        dist2 = np.einsum("ij,ij->i", to_camera, to_camera)
        cos_view = np.einsum("ij,ij->i", normals, to_camera) / np.sqrt(dist2)
        return np.clip(cos_view, 0.0, None) * (self.scene.camera_height_mm ** 2 / dist2)

    def trace(self, o: np.ndarray, d: np.ndarray):
        """First hit of rays (origins (N, 3), directions (N, 3)) in the part frame: t, surface (-1 belt, -2 none), normal."""
        n = len(d)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_best = np.where(d[:, 2] < 0, -o[:, 2] / d[:, 2], np.inf)
        surf = np.where(np.isfinite(t_best), -1, -2)
        normal = np.tile([0.0, 0.0, 1.0], (n, 1))
        for i, solid in enumerate(self.solids):
            # only rays passing the bounding sphere
            oc = solid.centre - o
            along = np.einsum("ij,ij->i", oc, d)
            dist2 = np.einsum("ij,ij->i", oc, oc) - along ** 2
            near = np.flatnonzero((dist2 <= solid.radius ** 2) & (along > -solid.radius))
            if len(near) == 0:
                continue
            t_in, t_out, nrm = solid.interval(o[near], d[near], normals=True)
            hit = (t_in <= t_out) & (t_in > EPS) & (t_in < t_best[near])
            idx = near[hit]
            t_best[idx] = t_in[hit]
            surf[idx] = i
            normal[idx] = nrm[hit]
        return t_best, surf, normal

    def visible(self, points: np.ndarray, camera: np.ndarray) -> np.ndarray:
        """Whether the segment from each part-frame point to the camera centre is free of every solid."""
        free = np.ones(len(points), dtype=bool)
        seg = camera - points
        length2 = np.einsum("ij,ij->i", seg, seg)
        for solid in self.solids:
            oc = solid.centre - points
            along = np.einsum("ij,ij->i", oc, seg) / length2
            closest = points + np.clip(along, 0, 1)[:, None] * seg - solid.centre
            near = np.flatnonzero(np.einsum("ij,ij->i", closest, closest) <= solid.radius ** 2)
            if len(near) == 0:
                continue
            t_in, t_out = solid.interval(points[near], seg[near])
            blocked = (t_in < t_out) & (t_out > 1e-6) & (t_in < 1.0 - 1e-9)
            free[near[blocked]] = False
        return free

    def candidates(self, travel: float) -> np.ndarray:
        """Fan rays (indices) whose light or view path passes near a part at this travel."""
        near = np.zeros(len(self.dirs), dtype=bool)
        source = self.rig.source
        camera = self.rig.centre
        for lo, hi in self.boxes:
            lo = lo - np.array([self.margin, travel + self.margin, self.margin])
            hi = hi + np.array([self.margin, -travel + self.margin, self.margin])
            near |= _segments_meet_box(np.broadcast_to(source, self.centre_hits.shape), self.centre_hits, lo, hi)
            near |= _segments_meet_box(self.centre_hits, np.broadcast_to(camera, self.centre_hits.shape), lo, hi)
        return np.flatnonzero(near)

    def stripe(self, travel: float) -> np.ndarray:
        """The laser's image (float32 HxW, DN before speckle and noise) with the belt at `travel` mm."""
        scene = self.scene
        h, w = self.size
        rays = self.candidates(travel)
        if len(rays) == 0:
            return self.belt_image.copy()
        k_count = len(self.origins)
        shift = np.array([0.0, travel, 0.0])  # world -> part frame
        o = np.repeat(self.origins + shift, len(rays), axis=0)
        d = np.tile(self.dirs[rays], (k_count, 1))
        weight = np.repeat(self.sheet_weights, len(rays)) * self.power
        albedo = np.array([s.albedo for s in self.solids] + [scene.belt_albedo])  # index -1: the belt
        specular = np.array([s.specular for s in self.solids] + [0.0])
        t, surf, normal = self.trace(o, d)
        ok = surf > -2
        hit = o[ok] + t[ok, None] * d[ok]
        s_ok = surf[ok]
        pts, power, normals = [hit], [weight[ok] * albedo[s_ok]], [normal[ok]]
        mirror = specular[s_ok] > 0
        if mirror.any():
            d_in, n_in = d[ok][mirror], normal[ok][mirror]
            refl = d_in - 2 * np.einsum("ij,ij->i", d_in, n_in)[:, None] * n_in
            start = hit[mirror] + 1e-6 * n_in
            t2, surf2, normal2 = self.trace(start, refl)
            ok2 = surf2 > -2
            pts.append(start[ok2] + t2[ok2, None] * refl[ok2])
            power.append(weight[ok][mirror][ok2] * specular[s_ok][mirror][ok2] * albedo[surf2[ok2]])
            normals.append(normal2[ok2])
        pts = np.vstack(pts)
        power = np.concatenate(power) * self.view_factor(pts, np.vstack(normals), self.rig.centre + shift)
        seen = self.visible(pts, self.rig.centre + shift)
        idx, wts = self._entries(self.rig.project(pts[seen] - shift), power[seen])
        # take out these rays' light on the empty belt, put in what they light now
        old_idx = self.belt_idx[:, rays].ravel()
        old_wts = self.belt_wts[:, rays].ravel() * (-self.power * scene.belt_albedo)
        all_idx = np.concatenate([old_idx, idx.ravel()])
        lo, hi = int(all_idx.min()), int(all_idx.max())
        delta = np.bincount(all_idx - lo, np.concatenate([old_wts, wts.ravel()]), minlength=hi - lo + 1)
        img = self.belt_image.copy()
        window = img.ravel()[lo:hi + 1]  # a view: only the rows touched change
        window += delta.astype(np.float32)
        np.maximum(window, 0.0, out=window)  # rounding of the take-out
        return img

    def _entries(self, pixels: np.ndarray, power: np.ndarray):
        """Splat entries (flat pixel index, weight), 16 per point: 2 columns (linear) x 8 rows (Gaussian lens blur)."""
        h, w = self.size
        u, v = pixels[:, 0], pixels[:, 1]
        ok = (u >= 0) & (u < w - 1) & (v >= -4) & (v < h + 4) & np.isfinite(u) & np.isfinite(v)
        u, v = np.where(ok, u, 0.0), np.where(ok, v, 0.0)
        u0 = np.floor(u).astype(np.int64)
        fu = u - u0
        v0 = np.floor(v).astype(np.int64)
        sigma = self.scene.psf_px
        rows = v0[:, None] + np.arange(-3, 5)[None, :]
        g = np.exp(-0.5 * ((rows - v[:, None]) / sigma) ** 2) / (math.sqrt(2 * math.pi) * sigma)
        g = np.where((rows >= 0) & (rows < h) & ok[:, None], g, 0.0)
        rows = np.clip(rows, 0, h - 1)
        p = power[:, None]
        idx = np.concatenate([rows * w + u0[:, None], rows * w + u0[:, None] + 1], axis=1)
        wts = np.concatenate([g * (p * (1.0 - fu)[:, None]), g * (p * fu[:, None])], axis=1)
        return idx, wts


def _part_box(part) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box (lo, hi) round a part in the part frame."""
    x0, x1, y0, y1 = part.bounds()
    half_diagonal = 0.5 * math.hypot(x1 - x0, y1 - y0)
    if part.planar:
        zmax = part.height_mm + float(np.hypot(*part.gradient())) * half_diagonal
    else:
        zmax = part.height_mm + part.cap_mm
    return np.array([x0, y0, 0.0]), np.array([x1, y1, zmax])


def _segments_meet_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether segments a-b (N, 3) pass through the axis-aligned box [lo, hi] (slab test)."""
    d = b - a
    t0 = np.zeros(len(a))
    t1 = np.ones(len(a))
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(3):
            inv = 1.0 / d[:, axis]
            ta = (lo[axis] - a[:, axis]) * inv
            tb = (hi[axis] - a[:, axis]) * inv
            near = np.where(np.isnan(ta), -np.inf, np.minimum(ta, tb))
            far = np.where(np.isnan(tb), np.inf, np.maximum(ta, tb))
            flat = d[:, axis] == 0
            outside = flat & ((a[:, axis] < lo[axis]) | (a[:, axis] > hi[axis]))
            t0 = np.maximum(t0, np.where(flat, -np.inf, near))
            t1 = np.minimum(t1, np.where(flat, np.inf, far))
            t1 = np.where(outside, -np.inf, t1)
    return t0 <= t1


def render_scan(scene: EnvelopeScene) -> EnvelopeScan:
    """Render every frame of the scene's scan; the randomness (noise, speckle, timing) is drawn from scene.seed."""
    rng = np.random.default_rng([int(scene.seed), 0x5CA4])
    renderer = Renderer(scene)
    h, w = renderer.size
    t, travel = frame_times(scene, rng)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    background = scene.ambient_dn * (1.0 - 0.25 * r2) + rng.normal(0.0, scene.fpn_dn, w).astype(np.float32)[None, :]
    background = background.astype(np.float32)
    k = 1.0 / max(scene.speckle, 1e-3) ** 2  # gamma shape for the speckle contrast
    # Read noise and speckle: windows at random offsets into a few frames of fresh random fields (drawing
    # 360k numbers per frame would cost more than the rendering; a pixel's values still change frame to frame).
    pad = NOISE_PAD
    noise = rng.standard_normal((NOISE_BANK, h + pad, w + pad), dtype=np.float32) * np.float32(scene.noise_dn)
    speckle = rng.gamma(k, 1.0 / k, (NOISE_BANK, h + pad, w + pad)).astype(np.float32)
    frames, records = [], []
    for ti, si in zip(t, travel):
        img = renderer.stripe(float(si))
        b, oy, ox = int(rng.integers(NOISE_BANK)), int(rng.integers(pad)), int(rng.integers(pad))
        img *= speckle[b, oy:oy + h, ox:ox + w]
        b, oy, ox = int(rng.integers(NOISE_BANK)), int(rng.integers(pad)), int(rng.integers(pad))
        img += noise[b, oy:oy + h, ox:ox + w]
        frames.append(cv2.add(img, background, dtype=cv2.CV_8U))  # rounds and saturates to 0..255
        records.append((int(round(ti * 1e6)), int(math.floor(si / scene.mm_per_count))))
    truth = scene.truth()
    truth.update({
        "source": "stripeline.sim.envelope",
        "frame": "map frame of the pipeline (x across, y = belt travel at which a belt point meets the sheet's foot)",
        "map_offset_mm": 0.0,
        "mm_per_count": scene.mm_per_count,
        "frames": len(frames),
        "fps": scene.fps,
        "motion": {"speed_mm_s": scene.speed_mm_s, "wobble": scene.wobble},
        "scene": scene.to_dict(),
    })
    return EnvelopeScan(scene, frames, records, travel, renderer.rig.calibration(scene), truth, renderer.rig)


def write_recording(scan: EnvelopeScan, folder) -> Path:
    """Write the scan as a recording `stripeline replay` reads (frames, frames.csv, calibration.json, truth.json)."""
    from stripeline.edge.recording import RecordingWriter  # the file format, not geometry

    folder = Path(folder)
    meta = {"source": "stripeline.sim.envelope", "seed": scan.scene.seed, "laser_channel": "red"}
    with RecordingWriter(folder, calibration=scan.calibration, meta=meta) as writer:
        t0 = scan.records[0][0] if scan.records else 0
        for frame, (t_us, encoder) in zip(scan.frames, scan.records):
            writer.write(frame, t_us - t0, encoder)
        writer.write_truth(scan.truth)
    return folder

"""Renderer of the one-shot rig with ground truth: projector, two cameras, planes, spheres, boxes, cylinders."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stripeline.edge.oneshot.model import Device, Rig
from stripeline.proto.errors import StripelineError


class SceneError(StripelineError):
    """A scene description is malformed; the message names the object at fault."""


# --- primitives: each intersects rays (o: (3,), d: (N, 3) unit) and returns (t, normal) -------------------
@dataclass(frozen=True)
class Plane:
    point: tuple = (0.0, 0.0, 0.0)
    normal: tuple = (0.0, 0.0, 1.0)
    albedo: tuple = (0.8, 0.8, 0.8)

    def intersect(self, o, d):
        n = np.asarray(self.normal, float)
        n = n / np.linalg.norm(n)
        den = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((np.asarray(self.point) - o) @ n) / den
        t = np.where(np.isfinite(t) & (t > 1e-6), t, np.inf)
        return t, np.broadcast_to(n, d.shape)

    def distance(self, p):
        n = np.asarray(self.normal, float)
        return np.abs((p - np.asarray(self.point)) @ (n / np.linalg.norm(n)))


@dataclass(frozen=True)
class Sphere:
    centre: tuple
    radius: float
    albedo: tuple = (0.8, 0.8, 0.8)

    def intersect(self, o, d):
        c = np.asarray(self.centre, float)
        oc = o - c
        b = d @ oc
        disc = b * b - (oc @ oc - self.radius**2)
        with np.errstate(invalid="ignore"):
            s = np.sqrt(disc)
        t0, t1 = -b - s, -b + s
        t = np.where(t0 > 1e-6, t0, np.where(t1 > 1e-6, t1, np.inf))
        t = np.where(disc >= 0, t, np.inf)
        p = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
        return t, (p - c) / self.radius

    def distance(self, p):
        return np.abs(np.linalg.norm(p - np.asarray(self.centre, float), axis=-1) - self.radius)


@dataclass(frozen=True)
class Box:
    """A box of size (sx, sy, sz) centred at `centre`, turned by `yaw` (rad) about the world z axis."""

    centre: tuple
    size: tuple
    yaw: float = 0.0
    albedo: tuple = (0.8, 0.8, 0.8)

    def intersect(self, o, d):
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # box frame -> world
        ol = (o - np.asarray(self.centre, float)) @ rot
        dl = d @ rot
        half = np.asarray(self.size, float) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dl
            ta = (-half - ol) * inv
            tb = (half - ol) * inv
        tmin = np.minimum(ta, tb)
        tmax = np.maximum(ta, tb)
        tmin = np.where(np.isnan(tmin), -np.inf, tmin)
        tmax = np.where(np.isnan(tmax), np.inf, tmax)
        tn = tmin.max(axis=1)
        tf = tmax.min(axis=1)
        hit = (tf >= tn) & (tf > 1e-6)
        t = np.where(hit, np.where(tn > 1e-6, tn, tf), np.inf)
        axis = np.argmax(tmin, axis=1)
        nl = np.zeros_like(dl)
        nl[np.arange(len(dl)), axis] = -np.sign(dl[np.arange(len(dl)), axis])
        return t, nl @ rot.T

    def distance(self, p):
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        q = np.abs((p - np.asarray(self.centre, float)) @ rot) - np.asarray(self.size, float) / 2
        return np.abs(np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0))


@dataclass(frozen=True)
class Cylinder:
    """A capped cylinder: centre of its axis, unit axis direction, radius and length."""

    centre: tuple
    axis: tuple
    radius: float
    length: float
    albedo: tuple = (0.8, 0.8, 0.8)

    def intersect(self, o, d):
        a = np.asarray(self.axis, float)
        a = a / np.linalg.norm(a)
        c = np.asarray(self.centre, float)
        oc = o - c
        da = d @ a
        oa = oc @ a
        dp = d - da[:, None] * a
        op = oc - oa * a
        qa = np.einsum("ij,ij->i", dp, dp)
        qb = 2 * (dp @ op)
        qc = op @ op - self.radius**2
        disc = qb * qb - 4 * qa * qc
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.sqrt(disc)
            ts = np.stack([(-qb - s) / (2 * qa), (-qb + s) / (2 * qa)], axis=1)
        zs = oa + ts * da[:, None]
        ok = (disc[:, None] >= 0) & (ts > 1e-6) & (np.abs(zs) <= self.length / 2)
        tside = np.where(ok, ts, np.inf).min(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            tc = np.stack([(self.length / 2 - oa) / da, (-self.length / 2 - oa) / da], axis=1)
        pc = oc + tc[..., None] * d[:, None, :]
        rc = np.linalg.norm(pc - np.einsum("ij,k->ijk", pc @ a, a), axis=2)
        okc = np.isfinite(tc) & (tc > 1e-6) & (rc <= self.radius)
        tcap = np.where(okc, tc, np.inf)
        capi = np.argmin(tcap, axis=1)
        tcap_min = tcap[np.arange(len(d)), capi]
        t = np.minimum(tside, tcap_min)
        p = oc + np.where(np.isfinite(t), t, 0.0)[:, None] * d
        radial = p - (p @ a)[:, None] * a
        n_side = radial / self.radius
        n_cap = np.where((capi == 0)[:, None], a, -a)
        n = np.where((tcap_min < tside)[:, None], n_cap, n_side)
        return t, n

    def distance(self, p):
        a = np.asarray(self.axis, float)
        a = a / np.linalg.norm(a)
        v = p - np.asarray(self.centre, float)
        along = v @ a
        rho = np.linalg.norm(v - along[..., None] * a, axis=-1)
        q = np.stack([rho - self.radius, np.abs(along) - self.length / 2], axis=-1)
        return np.abs(np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0))


KINDS = {"plane": Plane, "sphere": Sphere, "box": Box, "cylinder": Cylinder}


@dataclass
class Scene:
    """Objects, ambient light and the colour path: projector gamma, projector-to-camera crosstalk, noise."""

    objects: list
    ambient: tuple = (0.03, 0.03, 0.03)  # linear light added on every surface (times its albedo)
    crosstalk: tuple = ((0.92, 0.10, 0.03), (0.08, 0.88, 0.12), (0.02, 0.10, 0.90))
    gamma: float = 2.2  # projector input to light; the camera encodes with 1 / gamma
    gain: float = 1.0
    noise: float = 1.5  # Gaussian noise, camera counts (0-255)
    projector_blur: float = 1.0  # projector defocus, projector pixels (sigma)
    camera_blur: float = 0.6  # camera optics, camera pixels (sigma)
    supersample: int = 2
    seed: int = 0

    def intersect(self, o, d):
        """First hit of each ray: t (inf for none), unit normal, object index (-1 for none)."""
        best = np.full(len(d), np.inf)
        normal = np.zeros_like(d)
        idx = np.full(len(d), -1)
        for i, ob in enumerate(self.objects):
            t, n = ob.intersect(o, d)
            closer = t < best
            best = np.where(closer, t, best)
            normal = np.where(closer[:, None], n, normal)
            idx = np.where(closer, i, idx)
        return best, normal, idx

    def distance(self, p):
        """Distance (mm) from points (N, 3) to the nearest surface of the scene."""
        return np.min([ob.distance(p) for ob in self.objects], axis=0)

    @classmethod
    def from_dict(cls, d: dict, where: str = "scene") -> "Scene":
        objs = []
        for i, o in enumerate(d.get("objects", [])):
            kind = o.get("kind") if isinstance(o, dict) else None
            if kind not in KINDS:
                raise SceneError(f"{where}.objects[{i}]: kind must be one of {sorted(KINDS)}, got {kind!r}")
            args = {k: (tuple(v) if isinstance(v, list) else v) for k, v in o.items() if k != "kind"}
            try:
                objs.append(KINDS[kind](**args))
            except TypeError as exc:
                raise SceneError(f"{where}.objects[{i}] ({kind}): {exc}") from None
        if not objs:
            raise SceneError(f"{where}: no objects; give at least one plane, sphere, box or cylinder")
        rest = {k: (tuple(map(tuple, v)) if k == "crosstalk" else tuple(v) if isinstance(v, list) else v)
                for k, v in d.items() if k != "objects"}
        try:
            return cls(objs, **rest)
        except TypeError as exc:
            raise SceneError(f"{where}: {exc}") from None

    @classmethod
    def load(cls, path) -> "Scene":
        try:
            return cls.from_dict(json.loads(Path(path).read_text()), str(path))
        except (OSError, json.JSONDecodeError) as exc:
            raise SceneError(f"{path}: not a readable JSON scene ({exc})") from None


def pixel_grid(dev: Device, ss: int = 1):
    """Ray directions through `ss` x `ss` sub-pixel samples of every pixel (pixel i spans [i, i+1))."""
    off = (np.arange(ss) + 0.5) / ss
    xs = (np.arange(dev.h_pixels)[:, None] + off[None, :]).ravel()
    ys = (np.arange(dev.v_pixels)[:, None] + off[None, :]).ravel()
    nx, ny = np.meshgrid(xs, ys)
    return dev.rays(nx, ny).reshape(-1, 3)


@dataclass
class Capture:
    """One rendered camera image (RGB uint8) and its ground truth at the pixel centres."""

    image: np.ndarray
    points: np.ndarray  # (V, H, 3) world point seen by each pixel centre, NaN where nothing
    proj_u: np.ndarray  # (V, H) projector column lighting that point, NaN where unlit or shadowed
    object_id: np.ndarray  # (V, H) index of the object seen, -1 for none


def projector_depth(rig: Rig, scene: Scene, scale: int = 2):
    """Distance from the projector to the first surface along each (down-sampled) projector pixel's ray."""
    p = rig.projector.with_size(rig.projector.h_pixels // scale, rig.projector.v_pixels // scale)
    d = pixel_grid(p)
    t, _, _ = scene.intersect(rig.projector.centre, d)
    return t.reshape(p.v_pixels, p.h_pixels).astype(np.float32), scale


@dataclass
class _Samples:
    """Geometry of every camera sample: what it sees, where the projector lights it, how strongly."""

    points: np.ndarray
    idx: np.ndarray
    u: np.ndarray
    v: np.ndarray
    weight: np.ndarray  # Lambert factor towards the projector, zero where shadowed or unlit


def _samples(rig: Rig, scene: Scene, cam: Device, ss: int, depth_map) -> _Samples:
    d = pixel_grid(cam, ss)
    t, normal, idx = scene.intersect(cam.centre, d)
    pts = cam.centre + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    proj = rig.projector
    u, v = proj.project(pts)
    dist = np.linalg.norm(pts - proj.centre, axis=1)
    dm, scale = depth_map
    ui = np.nan_to_num(u / scale, nan=-1.0).clip(-1, dm.shape[1]).astype(int)
    vi = np.nan_to_num(v / scale, nan=-1.0).clip(-1, dm.shape[0]).astype(int)
    inside = (ui >= 0) & (ui < dm.shape[1]) & (vi >= 0) & (vi < dm.shape[0]) & (idx >= 0)
    # Lit unless a surface sits clearly nearer the projector along the same (nearest-sample) ray; the
    # tolerance covers the depth change across one depth sample on steep surfaces.
    dnear = dm[vi.clip(0, dm.shape[0] - 1), ui.clip(0, dm.shape[1] - 1)]
    lit = inside & (dist <= dnear + 2.0)
    to_proj = proj.centre - pts
    to_proj /= np.linalg.norm(to_proj, axis=1, keepdims=True)
    lambert = np.clip(np.einsum("ij,ij->i", normal, to_proj), 0, None)
    return _Samples(pts, idx, np.where(lit, u, np.nan), np.where(lit, v, np.nan),
                    (lambert * lit).astype(np.float32))


def _sample_pattern(pattern_lin: np.ndarray, s: _Samples) -> np.ndarray:
    """Projector light (linear, per channel) arriving at each sample: bilinear in the projector image."""
    n = len(s.weight)
    cols = 1024  # cv2.remap wants maps under 32767 on a side: lay the samples out in rows
    pad = (-n) % cols
    mapx = np.pad(np.nan_to_num(s.u - 0.5, nan=-10), (0, pad), constant_values=-10)
    mapy = np.pad(np.nan_to_num(s.v - 0.5, nan=-10), (0, pad), constant_values=-10)
    mapx = mapx.astype(np.float32).reshape(-1, cols)
    mapy = mapy.astype(np.float32).reshape(-1, cols)
    chans = pattern_lin.shape[2] if pattern_lin.ndim == 3 else 1
    out = np.empty((len(s.weight), chans), np.float32)
    for ch in range(chans):
        src = pattern_lin[:, :, ch] if pattern_lin.ndim == 3 else pattern_lin
        out[:, ch] = cv2.remap(np.ascontiguousarray(src), mapx, mapy, cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0).ravel()[:n]
    return out * s.weight[:, None]


def _albedo(scene: Scene, idx):
    return np.array([ob.albedo for ob in scene.objects] + [(0, 0, 0)], np.float32)[idx]


def _finish(scene: Scene, lin_rgb: np.ndarray, cam: Device, ss: int, seed: int) -> np.ndarray:
    """Linear camera samples to the 8-bit picture: pixel integration, optics blur, gamma, noise."""
    img = lin_rgb.reshape(cam.v_pixels * ss, cam.h_pixels * ss, 3)
    if ss > 1:  # pixel integration: the mean of each ss x ss block
        img = cv2.resize(img, (cam.h_pixels, cam.v_pixels), interpolation=cv2.INTER_AREA)
    if scene.camera_blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), scene.camera_blur)
    img = np.clip(img * scene.gain, 0, 1) ** (1.0 / scene.gamma) * 255.0
    if scene.noise > 0:
        img = img + np.random.default_rng(seed).normal(0, scene.noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _linear_pattern(scene: Scene, pattern_rgb: np.ndarray) -> np.ndarray:
    lin = (pattern_rgb.astype(np.float32) / 255.0) ** scene.gamma
    if scene.projector_blur > 0:
        lin = cv2.GaussianBlur(lin, (0, 0), scene.projector_blur)
    return np.ascontiguousarray(lin)


def render(rig: Rig, scene: Scene, pattern_rgb: np.ndarray, which: str = "cam1",
           depth_map=None, truth: bool = True) -> Capture:
    """Render what camera `which` sees of `scene` lit by the projector showing `pattern_rgb` (RGB uint8)."""
    cam = getattr(rig, which)
    proj = rig.projector
    if pattern_rgb.shape[:2] != (proj.v_pixels, proj.h_pixels):
        raise SceneError(f"pattern image is {pattern_rgb.shape[1]}x{pattern_rgb.shape[0]}, "
                         f"projector is {proj.h_pixels}x{proj.v_pixels}")
    lin = _linear_pattern(scene, pattern_rgb)
    if depth_map is None:
        depth_map = projector_depth(rig, scene)
    ss = max(1, int(scene.supersample))
    smp = _samples(rig, scene, cam, ss, depth_map)
    light = _sample_pattern(lin, smp) @ np.asarray(scene.crosstalk, np.float32).T
    col = _albedo(scene, smp.idx) * (light + np.asarray(scene.ambient, np.float32))
    image = _finish(scene, col, cam, ss, scene.seed + (0 if which == "cam1" else 7919))
    if not truth:
        return Capture(image, None, None, None)
    # Ground truth at the pixel centres (one ray each).
    gt = _samples(rig, scene, cam, 1, depth_map)
    shape = (cam.v_pixels, cam.h_pixels)
    pts = np.where((gt.idx >= 0)[:, None], gt.points, np.nan)
    return Capture(image, pts.reshape(*shape, 3), gt.u.reshape(shape), gt.idx.reshape(shape))


# --- calibration captures: a 9 x 9 dot grid on a flat panel at known heights ------------------------------
def dot_grid(cols: int = 9, rows: int = 9, width: int = 1024, height: int = 768, step_x: float = 80.0,
             step_y: float = 60.0):
    """Projector pixel coordinates (row-major) of a dot grid centred on the projector's centre.

    The default spacing keeps all 81 dots inside both cameras of the nominal rig from 0 to 150 mm.
    """
    xs = width / 2 + (np.arange(cols) - (cols - 1) / 2) * step_x
    ys = height / 2 + (np.arange(rows) - (rows - 1) / 2) * step_y
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def dot_pattern(points, width: int = 1024, height: int = 768, radius: float = 5.0) -> np.ndarray:
    """An anti-aliased white-dot projector image (RGB uint8) with dots centred on `points`."""
    ss = 4
    img = np.zeros((height, width), np.float32)
    for px, py in points:
        x0, x1 = max(0, int(px - radius - 2)), min(width, int(px + radius + 3))
        y0, y1 = max(0, int(py - radius - 2)), min(height, int(py + radius + 3))
        # Coverage of each pixel by the disc, from ss x ss samples inside it.
        sx = x0 + (np.arange((x1 - x0) * ss) + 0.5) / ss - px
        sy = y0 + (np.arange((y1 - y0) * ss) + 0.5) / ss - py
        inside = (sx[None, :] ** 2 + sy[:, None] ** 2) <= radius * radius
        cover = inside.reshape(y1 - y0, ss, x1 - x0, ss).mean(axis=(1, 3))
        img[y0:y1, x0:x1] = np.maximum(img[y0:y1, x0:x1], cover)
    return np.repeat((img * 255).round().astype(np.uint8)[:, :, None], 3, axis=2)


def render_dot_captures(rig: Rig, out_dir, heights, grid=None, noise: float = 2.0, tilt=(0.0, 0.0),
                        seed: int = 0, progress=None) -> dict:
    """Render the paper's calibration captures (panel at each height, both cameras) and a manifest.json.
    `progress`: an edge.progress.Progress stepped once per image."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    proj = rig.projector
    if grid is None:
        grid = dot_grid(width=proj.h_pixels, height=proj.v_pixels)
    pattern = dot_pattern(grid, proj.h_pixels, proj.v_pixels)
    views = []
    for i, z in enumerate(heights):
        normal = (-tilt[0], -tilt[1], 1.0)
        scene = Scene([Plane((0.0, 0.0, float(z)), normal, (0.85, 0.85, 0.85))], noise=noise,
                      seed=seed + 31 * i, supersample=1)
        dm = projector_depth(rig, scene)
        view = {"z": float(z)}
        for cam in ("cam1", "cam2"):
            cap = render(rig, scene, pattern, cam, dm, truth=False)
            name = f"{cam}_z{i:02d}.png"
            cv2.imwrite(str(out / name), cv2.cvtColor(cap.image, cv2.COLOR_RGB2BGR))
            view[cam] = name
            if progress is not None:
                progress.step(f"{name} (panel at {float(z):g} mm)")
        views.append(view)
    manifest = {"format": "stripeline-oneshot-dots/1", "grid": {"cols": 9, "rows": 9,
                "points": np.asarray(grid).round(4).tolist()}, "views": views}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


# --- colour trials: stripes of one input colour on the flat panel -------------------------------------
def render_colour_trials(rig: Rig, colours, scene: Scene, which: str = "cam1", size=(160, 120)):
    """Small camera images of the panel under stripes of each input colour (paper 000, section 4.1).

    The geometry is the same for every trial, so it is computed once and only the colour path (gamma,
    crosstalk, ambient, noise) is applied per colour.
    """
    proj = rig.projector
    mask = np.zeros((proj.v_pixels, proj.h_pixels, 3), np.uint8)
    for x0 in range(0, proj.h_pixels, 64):  # wide stripes: the trial looks at colour, not geometry
        mask[:, x0:x0 + 40] = 255
    cam = getattr(rig, which).with_size(*size)
    small = Rig(proj, cam, cam)
    ss = max(1, int(scene.supersample))
    smp = _samples(small, scene, cam, ss, projector_depth(small, scene, 4))
    m = _sample_pattern(_linear_pattern(scene, mask)[:, :, :1], smp)  # (N, 1) white-light irradiance
    alb = _albedo(scene, smp.idx)
    xt = np.asarray(scene.crosstalk, np.float32)
    for i, rgb in enumerate(colours):
        c_lin = (np.asarray(rgb, np.float32) / 255.0) ** scene.gamma
        col = alb * (m * (xt @ c_lin)[None, :] + np.asarray(scene.ambient, np.float32))
        yield tuple(int(c) for c in rgb), _finish(scene, col, cam, ss, scene.seed + 101 * i + (which == "cam2"))


def demo_scene() -> Scene:
    """The default scene of `stripeline oneshot render`: a plane with a sphere, a box and a lying cylinder."""
    return Scene([Plane((0, 0, 0), (0, 0, 1), (0.8, 0.8, 0.8)), Sphere((0, 0, 60), 60, (0.9, 0.85, 0.8)),
                  Box((-150, 50, 25), (80, 60, 50), 0.3, (0.75, 0.8, 0.8)),
                  Cylinder((120, -80, 30), (0, 1, 0), 30, 120, (0.8, 0.8, 0.75))])

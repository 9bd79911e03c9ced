"""Renderer of a one-camera projector rig from an OpenCV-style calibration, with ground truth per pixel.

Independent of the decoder and triangulation under test: camera rays come from `cv2.undistortPointsIter`,
scene points go into the projector by `cv2.projectPoints`, and every surface (plane, sphere, oriented box,
a hand-like freeform height field) is met by its own explicit ray intersection.  The camera frame is the
world frame (mm); the projector follows OpenCV's stereo convention: X_projector = R X_camera + T.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from stripeline.proto.argtypes import finite_float, int_range

EPS = 1e-9


def default_rig(cam_size=(640, 480)) -> dict:
    """A plausible rig: camera with barrel distortion, projector 1024x768 200 mm to its right, aimed at z = 650 mm."""
    w, h = cam_size
    s = w / 640.0
    cam_K = np.array([[900.0 * s, 0, (w - 1) / 2 + 4.0 * s], [0, 902.0 * s, (h - 1) / 2 - 3.0 * s], [0, 0, 1]])
    proj_K = np.array([[1500.0, 0, 515.0], [0, 1502.0, 395.0], [0, 0, 1]])
    centre = np.array([200.0, -25.0, 0.0])
    z = np.array([0.0, 0.0, 650.0]) - centre
    z /= np.linalg.norm(z)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])  # rows: the projector's axes in camera coordinates
    return {"cam_K": cam_K, "cam_dist": np.array([-0.11, 0.09, 0.0008, -0.0006, 0.0]), "cam_size": [w, h],
            "proj_K": proj_K, "proj_dist": np.array([0.025, -0.03, 0.0, 0.0, 0.0]), "proj_size": [1024, 768],
            "R": R, "T": -R @ centre}


# ---- surfaces: each gives, for rays o + t d (d unit), the nearest t > 0 (inf for a miss) and the normal ----

@dataclass
class Plane:
    point: tuple
    normal: tuple
    albedo: tuple = (0.8, 0.8, 0.8)

    def hit(self, o, d):
        n = np.asarray(self.normal, float)
        n = n / np.linalg.norm(n)
        den = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((np.asarray(self.point, float) - o) @ n) / den
        t = np.where((np.abs(den) > EPS) & (t > 1e-6), t, np.inf)
        return t, np.broadcast_to(n, d.shape)

    def distance(self, p):
        n = np.asarray(self.normal, float)
        return (p - np.asarray(self.point, float)) @ (n / np.linalg.norm(n))


@dataclass
class Sphere:
    centre: tuple
    radius: float
    albedo: tuple = (0.8, 0.8, 0.8)

    def hit(self, o, d):
        c = np.asarray(self.centre, float)
        oc = o - c
        b = np.einsum("ij,ij->i", d, oc) if oc.ndim == 2 else d @ oc
        cc = (np.einsum("ij,ij->i", oc, oc) if oc.ndim == 2 else oc @ oc) - self.radius ** 2
        disc = b * b - cc
        sq = np.sqrt(np.maximum(disc, 0))
        t0, t1 = -b - sq, -b + sq
        t = np.where(t0 > 1e-6, t0, np.where(t1 > 1e-6, t1, np.inf))
        t = np.where(disc >= 0, t, np.inf)
        p = o + np.where(np.isfinite(t), t, 0)[:, None] * d
        return t, (p - c) / self.radius


@dataclass
class Box:
    centre: tuple
    size: tuple
    rvec: tuple = (0.0, 0.0, 0.0)  # Rodrigues vector: box frame -> camera frame
    albedo: tuple = (0.8, 0.8, 0.8)

    def hit(self, o, d):
        Rb = cv2.Rodrigues(np.asarray(self.rvec, float).reshape(3, 1))[0]
        c = np.asarray(self.centre, float)
        ol = (o - c) @ Rb  # into the box frame (rows times R = R^T applied)
        dl = d @ Rb
        half = np.asarray(self.size, float) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(np.abs(dl) > EPS, dl, EPS)
            ta, tb = (-half - ol) * inv, (half - ol) * inv
        tmin, tmax = np.minimum(ta, tb), np.maximum(ta, tb)
        tn, tf = tmin.max(axis=1), tmax.min(axis=1)
        t = np.where((tn <= tf) & (tf > 1e-6), np.where(tn > 1e-6, tn, tf), np.inf)
        axis = np.where(tn > 1e-6, tmin.argmax(axis=1), tmax.argmin(axis=1))  # the face met
        pl = ol + np.where(np.isfinite(t), t, 0)[:, None] * dl
        nl = np.zeros_like(pl)
        idx = np.arange(len(pl))
        nl[idx, axis] = np.sign(pl[idx, axis])
        return t, nl @ Rb.T


@dataclass
class HandField:
    """A hand-like freeform: a height field z = z0 - H(x, y) facing the camera (palm, four fingers, thumb).

    Only where H exceeds 1 mm is the surface there; ray crossings are found by marching and bisection.
    """

    z0: float = 600.0
    centre: tuple = (0.0, 0.0)
    scale: float = 1.0
    albedo: tuple = (0.85, 0.62, 0.5)
    bumps: list = field(default_factory=lambda: [
        # (dx, dy, sigma_along, sigma_across, angle rad, height mm): palm, four fingers, thumb
        (0, 30, 42, 36, 0.0, 28), (-33, -45, 30, 8, 0.18, 18), (-11, -58, 36, 8, 0.05, 20),
        (12, -56, 34, 8, -0.05, 19), (33, -42, 27, 7, -0.2, 16), (-58, 30, 28, 9, 1.0, 15)])

    def height(self, x, y):
        H = np.zeros_like(x)
        for dx, dy, sa, sc, ang, hgt in self.bumps:
            u = (x - self.centre[0] - dx * self.scale)
            v = (y - self.centre[1] - dy * self.scale)
            a = np.cos(ang) * v + np.sin(ang) * u  # along the finger (fingers point up, -y)
            b = -np.sin(ang) * v + np.cos(ang) * u
            H = np.maximum(H, hgt * self.scale * np.exp(-0.5 * ((a / (sa * self.scale)) ** 2 + (b / (sc * self.scale)) ** 2)))
        return H

    def _f(self, p):
        return p[..., 2] - (self.z0 - self.height(p[..., 0], p[..., 1]))

    def hit(self, o, d, steps: int = 20):
        o = np.broadcast_to(o, d.shape)
        t = np.full(len(d), np.inf)
        n = np.zeros_like(d)
        # Only rays that pass over the hand's footprint (a square of 2 x 120 mm) in its depth band can hit it.
        hmax = max(b[5] for b in self.bumps) * self.scale
        r = 120 * self.scale
        dz = np.where(np.abs(d[:, 2]) > EPS, d[:, 2], EPS)
        near = (self.z0 - hmax - 1 - o[:, 2]) / dz
        far = (self.z0 + 1 - o[:, 2]) / dz
        pa, pb = o + near[:, None] * d, o + far[:, None] * d
        cx, cy = self.centre
        cand = ((np.minimum(pa[:, 0], pb[:, 0]) < cx + r) & (np.maximum(pa[:, 0], pb[:, 0]) > cx - r)
                & (np.minimum(pa[:, 1], pb[:, 1]) < cy + r) & (np.maximum(pa[:, 1], pb[:, 1]) > cy - r)
                & (np.maximum(near, far) > 0))
        idx = np.flatnonzero(cand)
        if len(idx):
            t[idx], n[idx] = self._march(np.ascontiguousarray(o[idx]), d[idx], steps)
        return t, n

    def _march(self, o, d, steps):
        hmax = max(b[5] for b in self.bumps) * self.scale
        dz = np.where(np.abs(d[:, 2]) > EPS, d[:, 2], EPS)
        ta, tb = (self.z0 - hmax - 1 - o[:, 2]) / dz, (self.z0 + 1 - o[:, 2]) / dz
        t0, t1 = np.maximum(np.minimum(ta, tb), 1e-6), np.maximum(ta, tb)
        ts = t0[:, None] + (t1 - t0)[:, None] * np.linspace(0, 1, steps)[None, :]
        p = o[:, None, :] + ts[..., None] * d[:, None, :]
        f = self._f(p)
        s = np.sign(f)
        cross = (s[:, :-1] != s[:, 1:]) & (s[:, :-1] != 0)
        first = np.where(cross.any(axis=1), cross.argmax(axis=1), -1)
        ok = (first >= 0) & (t1 > t0)
        idx = np.arange(len(d))
        lo = np.where(ok, ts[idx, np.maximum(first, 0)], 0.0)
        hi = np.where(ok, ts[idx, np.maximum(first, 0) + 1], 0.0)
        flo = np.where(ok, f[idx, np.maximum(first, 0)], 0.0)
        for _ in range(16):  # 1/65536 of a ~5 mm step
            mid = (lo + hi) / 2
            fm = self._f(o + mid[:, None] * d)
            same = np.sign(fm) == np.sign(flo)
            lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
        t = (lo + hi) / 2
        pt = o + t[:, None] * d
        ok &= self.height(pt[:, 0], pt[:, 1]) > 1.0
        e = 0.01
        gx = (self.height(pt[:, 0] + e, pt[:, 1]) - self.height(pt[:, 0] - e, pt[:, 1])) / (2 * e)
        gy = (self.height(pt[:, 0], pt[:, 1] + e) - self.height(pt[:, 0], pt[:, 1] - e)) / (2 * e)
        n = np.column_stack([-gx, -gy, -np.ones_like(gx)])  # surface z = z0 - H: faces -z (the camera)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return np.where(ok, t, np.inf), n


@dataclass
class ProcamScene:
    objects: list
    ambient: tuple = (0.02, 0.02, 0.02)  # ambient light, relative to the projector's full white
    projector_gamma: float = 2.2
    camera_gamma: float = 1.0  # the camera encodes I ** (1 / gamma)
    gain: float = 0.9  # camera counts at full white on albedo 1, facing the projector, as a share of 255
    noise: float = 1.0  # Gaussian sigma, counts
    crosstalk: tuple = ((1.0, 0.06, 0.02), (0.05, 1.0, 0.06), (0.02, 0.08, 1.0))  # camera channel <- projector
    projector_blur: float = 0.6  # px, Gaussian sigma of the projector's defocus
    camera_blur: float = 0.4
    supersample: int = 2
    seed: int = 0


def demo_objects() -> list:
    return [Plane((0, 0, 720), (0, 0, -1), (0.8, 0.8, 0.8)), Sphere((-90, 20, 600), 60, (0.8, 0.8, 0.78)),
            Box((110, 30, 620), (80, 70, 60), (0.2, -0.5, 0.1), (0.75, 0.78, 0.8))]


def _hits(objects, o, d):
    best = np.full(len(d), np.inf)
    normal = np.zeros_like(d)
    oid = np.full(len(d), -1)
    for i, ob in enumerate(objects):
        t, n = ob.hit(o, d)
        better = t < best
        best = np.where(better, t, best)
        normal[better] = np.broadcast_to(n, d.shape)[better]
        oid[better] = i
    return best, normal, oid


def camera_rays(rig: dict, xy: np.ndarray) -> np.ndarray:
    """Unit ray directions (camera frame) of OpenCV pixel positions (N, 2), through the lens distortion."""
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)
    und = cv2.undistortPointsIter(xy.reshape(-1, 1, 2).astype(np.float64), np.asarray(rig["cam_K"], float),
                                  np.asarray(rig["cam_dist"], float), None, None, crit).reshape(-1, 2)
    d = np.column_stack([und, np.ones(len(und))])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def project(rig: dict, pts: np.ndarray) -> np.ndarray:
    """Projector pixel positions (OpenCV) of camera-frame points (N, 3)."""
    rvec = cv2.Rodrigues(np.asarray(rig["R"], float))[0]
    uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3).astype(np.float64), rvec, np.asarray(rig["T"], float),
                              np.asarray(rig["proj_K"], float), np.asarray(rig["proj_dist"], float))
    return uv.reshape(-1, 2)


def sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, 3) of a float image at OpenCV pixel positions uv (N, 2); 0 outside."""
    n = len(uv)
    cols = 1024
    pad = np.full(((n + cols - 1) // cols * cols, 2), -10.0, np.float32)
    pad[:n] = uv
    m = pad.reshape(-1, cols, 2)  # remap wants maps under 32767 rows and columns
    out = cv2.remap(img, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.reshape(-1, 3)[:n]


@dataclass
class Capture:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    points: np.ndarray  # (H, W, 3) camera-frame mm at each pixel centre, NaN where no surface
    proj_uv: np.ndarray  # (H, W, 2) projector pixel (OpenCV) at each pixel centre, NaN where unlit (shadow, outside)
    object_id: np.ndarray  # (H, W) int, -1 for none


def _surface(rig, scene, xy):
    """For camera pixel positions: surface points, normals, object, projector pixel, lit mask, projector cosine."""
    d = camera_rays(rig, xy)
    o = np.zeros(3)
    t, n, oid = _hits(scene.objects, o, d)
    hit = np.isfinite(t)
    p = np.where(hit[:, None], t[:, None] * d, np.nan)
    n = np.where((np.einsum("ij,ij->i", n, d) > 0)[:, None], -n, n)  # face the camera
    R, T = np.asarray(rig["R"], float), np.asarray(rig["T"], float)
    cp = -R.T @ T
    to_p = cp - np.where(hit[:, None], p, 0)
    dist = np.linalg.norm(to_p, axis=1)
    dp = to_p / np.maximum(dist, EPS)[:, None]
    cos = np.einsum("ij,ij->i", n, dp)
    lit = hit & (cos > 0.02)
    # Shadows: anything between the point and the projector.
    idx = np.flatnonzero(lit)
    if len(idx):
        origin = p[idx] + 0.05 * n[idx]
        ts, _, _ = _hits(scene.objects, origin, dp[idx])
        lit[idx[ts < dist[idx] - 0.1]] = False
    uv = np.full((len(d), 2), np.nan)
    if lit.any():
        pp = (R @ p[lit].T).T + T
        front = pp[:, 2] > 1.0
        q = np.full((lit.sum(), 2), np.nan)
        q[front] = project(rig, p[lit][front])
        uv[lit] = q
    w, h = rig["proj_size"]
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
    lit &= inside
    uv[~lit] = np.nan
    return p, oid, uv, lit, np.clip(cos, 0, 1), dist


def render(rig: dict, scene: ProcamScene, proj_image: np.ndarray, *, with_truth: bool = True,
           supersample: int | None = None) -> Capture:
    """The camera image of `scene` lit by `proj_image` (RGB uint8 at the projector's resolution).

    `supersample` overrides the scene's (1 will do for flat white or off frames)."""
    w, h = rig["cam_size"]
    ph, pw = proj_image.shape[:2]
    if (pw, ph) != tuple(rig["proj_size"]):
        raise ValueError(f"projector image is {pw}x{ph}, the rig's projector {rig['proj_size']}")
    lin = (proj_image.astype(np.float32) / 255.0) ** scene.projector_gamma
    if scene.projector_blur > 0:
        lin = cv2.GaussianBlur(lin, (0, 0), scene.projector_blur)
    rng = np.random.default_rng(scene.seed)
    ss = supersample or scene.supersample
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    gx, gy = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    acc = np.zeros((h * w, 3))
    albedo = np.array([ob.albedo for ob in scene.objects] + [(0, 0, 0)], float)
    ct = np.asarray(scene.crosstalk, float)
    ref = 650.0
    for oy in offs:
        for ox in offs:
            xy = np.column_stack([(gx + ox).ravel(), (gy + oy).ravel()])
            p, oid, uv, lit, cos, dist = _surface(rig, scene, xy)
            light = np.zeros((len(xy), 3), np.float32)
            if lit.any():
                m = uv[lit].astype(np.float32)
                light[lit] = sample(lin, m)
            fall = (ref / np.where(lit, dist, ref)) ** 2
            irr = light * (cos * fall)[:, None] @ ct.T + np.asarray(scene.ambient)
            acc += albedo[oid] * irr
    acc /= ss * ss
    img = scene.gain * acc.reshape(h, w, 3)
    if scene.camera_blur > 0:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), scene.camera_blur)
    img = np.clip(img, 0, 1) ** (1.0 / scene.camera_gamma) * 255.0
    img = img + rng.normal(0, scene.noise, img.shape)
    image = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if not with_truth:
        return Capture(image, None, None, None)
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    p, oid, uv, lit, _, _ = _surface(rig, scene, xy)
    return Capture(image, p.reshape(h, w, 3), uv.reshape(h, w, 2), oid.reshape(h, w))


def flat(rig: dict, level: int) -> np.ndarray:
    """A uniform projector image (white frame: 255; off frame: 0)."""
    w, h = rig["proj_size"]
    return np.full((h, w, 3), level, np.uint8)


# ---- calibration captures: a printed chessboard beside a projected one, on a white panel ------------------

def chessboard_image(cols: int, rows: int, square: int, origin: tuple, size: tuple) -> np.ndarray:
    """Projector image with a chessboard of (cols+1) x (rows+1) squares of `square` px starting at pixel `origin`.

    Inner corner (i, j) lies at OpenCV pixel (ox + (i+1) square - 0.5, oy + (j+1) square - 0.5): the boundary
    between two pixels.
    """
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    ox, oy = origin
    for j in range(rows + 1):
        for i in range(cols + 1):
            if (i + j) % 2 == 0:
                img[oy + j * square: oy + (j + 1) * square, ox + i * square: ox + (i + 1) * square] = 0
    # The projected board on a white margin; outside it the projector is dark.
    out = np.zeros_like(img)
    m = square // 2
    out[max(oy - m, 0):oy + (rows + 1) * square + m, max(ox - m, 0):ox + (cols + 1) * square + m] = 255
    y0, y1, x0, x1 = oy, oy + (rows + 1) * square, ox, ox + (cols + 1) * square
    out[y0:y1, x0:x1] = img[y0:y1, x0:x1]
    return out


@dataclass
class PrintedPanel:
    """A white panel (board frame: x right, y down, z into the panel) with a printed chessboard on its left part."""

    rvec: tuple
    tvec: tuple  # board frame -> camera frame: X_c = R X_b + t
    cols: int = 8  # inner corners
    rows: int = 6
    square: float = 25.0  # mm
    x_range: tuple = (-40.0, 450.0)  # the panel's extent in the board frame, mm
    y_range: tuple = (-160.0, 300.0)
    black: float = 0.06
    white: float = 0.85

    def hit(self, o, d):
        Rb = cv2.Rodrigues(np.asarray(self.rvec, float).reshape(3, 1))[0]
        t0 = np.asarray(self.tvec, float)
        n = Rb[:, 2]
        den = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((t0 - o) @ n) / den
        t = np.where((np.abs(den) > EPS) & (t > 1e-6), t, np.inf)
        p = o + np.where(np.isfinite(t), t, 0)[:, None] * d
        pb = (p - t0) @ Rb
        inside = ((pb[:, 0] >= self.x_range[0]) & (pb[:, 0] <= self.x_range[1]) & (pb[:, 1] >= self.y_range[0])
                  & (pb[:, 1] <= self.y_range[1]))
        return np.where(inside, t, np.inf), np.broadcast_to(-n, d.shape)

    def albedo_at(self, p):
        Rb = cv2.Rodrigues(np.asarray(self.rvec, float).reshape(3, 1))[0]
        pb = (p - np.asarray(self.tvec, float)) @ Rb
        i = np.floor(pb[:, 0] / self.square).astype(int)
        j = np.floor(pb[:, 1] / self.square).astype(int)
        on = (i >= 0) & (i <= self.cols) & (j >= 0) & (j <= self.rows)
        black = on & ((i + j) % 2 == 0)
        return np.where(black, self.black, self.white)

    def object_points(self) -> np.ndarray:
        u, v = np.meshgrid(np.arange(1, self.cols + 1), np.arange(1, self.rows + 1))
        return np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)]) * [self.square, self.square, 1]


def render_panels(rig: dict, panels: list, proj_images: list, *, room: float = 0.8, dim: float = 0.06,
                  projector: float = 0.9, noise: float = 1.0, seed: int = 0, supersample: int = 2) -> list:
    """Calibration poses: for each panel, (printed, projected) RGB images.

    printed: room light `room`, projector dark; projected: room light `dim`, projector showing that panel's
    image of `proj_images`.  The camera's rays are traced through its lens once for all panels.
    """
    w, h = rig["cam_size"]
    gx, gy = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    rays = [camera_rays(rig, np.column_stack([(gx + ox).ravel(), (gy + oy).ravel()])) for oy in offs for ox in offs]
    R, T = np.asarray(rig["R"], float), np.asarray(rig["T"], float)
    cp = -R.T @ T
    rng = np.random.default_rng(seed)
    out = []
    for panel, proj_image in zip(panels, proj_images):
        lin = cv2.GaussianBlur((proj_image.astype(np.float32) / 255.0) ** 2.2, (0, 0), 0.6)
        acc_a, acc_b = np.zeros(h * w), np.zeros((h * w, 3))
        for d in rays:
            t, n = panel.hit(np.zeros(3), d)
            hit = np.flatnonzero(np.isfinite(t))
            p = t[hit, None] * d[hit]
            alb = panel.albedo_at(p)
            pp = (R @ p.T).T + T
            uv = np.full((len(hit), 2), -10.0)
            front = pp[:, 2] > 1
            uv[front] = project(rig, p[front])
            light = sample(lin, uv.astype(np.float32))
            to_p = cp - p
            cos = np.abs(to_p @ np.asarray(n[0])) / np.linalg.norm(to_p, axis=1)
            acc_a[hit] += alb * room
            acc_b[hit] += alb[:, None] * (dim + projector * light * cos[:, None])
        pair = []
        for acc in (np.repeat(acc_a[:, None], 3, axis=1), acc_b):
            img = cv2.GaussianBlur((acc / len(rays)).reshape(h, w, 3).astype(np.float32), (0, 0), 0.5) * 255.0
            img += rng.normal(0, noise, img.shape)
            pair.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        out.append(tuple(pair))
    return out


PROJECTED_BOARD = {"cols": 6, "rows": 4, "square": 40}  # inner corners, px; placed per pose
BLANK = (290.0, 70.0)  # board-frame middle of the panel's blank part (the print covers 0..180 x 0..140 mm)


def calibration_poses(rig: dict, count: int = 8, seed: int = 0, board=PROJECTED_BOARD) -> list:
    """[(panel, projected board origin)]: the projected board moves over the projector image from pose to pose
    (so the projector's whole lens is seen); each panel at 520..780 mm, tilted up to ~25 degrees, is placed
    so that the middle of its blank part meets the projector ray through that board's centre, and turned
    half round where needed so that its print lies towards the middle of the camera's view."""
    rng = np.random.default_rng(seed)
    w, h = rig["proj_size"]
    bw, bh = (board["cols"] + 1) * board["square"], (board["rows"] + 1) * board["square"]
    # Spots over the middle ~70 % of the projector image (the print must stay in the camera's view too).
    xs = np.linspace(0.15 * (w - bw), 0.85 * (w - bw), 3).astype(int)
    ys = np.linspace(0.2 * (h - bh), 0.8 * (h - bh), 3).astype(int)
    spots = [(int(x), int(y)) for y in ys for x in xs]
    order = [4, 0, 8, 2, 6, 1, 7, 3, 5]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)
    R, T = np.asarray(rig["R"], float), np.asarray(rig["T"], float)
    cp = -R.T @ T
    poses = []
    for i in range(count):
        origin = spots[order[i % len(order)]]
        cu, cv_ = origin[0] + bw / 2 - 0.5, origin[1] + bh / 2 - 0.5
        und = cv2.undistortPointsIter(np.array([[[cu, cv_]]]), np.asarray(rig["proj_K"], float),
                                      np.asarray(rig["proj_dist"], float), None, None, crit).ravel()
        ray = R.T @ np.array([und[0], und[1], 1.0])
        tilt = np.array([rng.uniform(-0.35, 0.35), rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)])
        depth = rng.uniform(560, 760)
        p = cp + (depth - cp[2]) / ray[2] * ray
        Rb = cv2.Rodrigues(tilt.reshape(3, 1))[0]
        if p[0] < 20:  # the board is left of the view's middle: the print goes to its right
            Rb = Rb @ np.diag([-1.0, -1.0, 1.0])
        rv = cv2.Rodrigues(Rb)[0].ravel()
        blank = np.array([BLANK[0], BLANK[1], 0.0])
        poses.append((PrintedPanel(tuple(rv), tuple(p - Rb @ blank), cols=8, rows=6, square=20.0), origin))
    return poses


# ---- scoring against the ground truth -------------------------------------------------------------------------

def truth_at(cap: Capture, xy: np.ndarray):
    """Ground truth at sub-pixel positions (OpenCV) along rows: projector column and point, NaN where unsure.

    Interpolated between the two pixel centres either side, only where both lie lit on one object and
    the projector column changes by under 3 px between them (no occlusion or shadow edge between).
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    h, w = cap.object_id.shape
    x0 = np.clip(np.floor(xy[:, 0]).astype(int), 0, w - 2)
    y = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
    f = (xy[:, 0] - x0)[:, None]
    u0, u1 = cap.proj_uv[y, x0, 0], cap.proj_uv[y, x0 + 1, 0]
    ok = (cap.object_id[y, x0] == cap.object_id[y, x0 + 1]) & (cap.object_id[y, x0] >= 0) & (np.abs(u1 - u0) < 3)
    u = np.where(ok, u0 * (1 - f[:, 0]) + u1 * f[:, 0], np.nan)
    p = np.where(ok[:, None], cap.points[y, x0] * (1 - f) + cap.points[y, x0 + 1] * f, np.nan)
    return u, p, np.where(ok, cap.object_id[y, x0], -1)


def visible_crossings(cap: Capture, columns: np.ndarray) -> int:
    """How many times, over all rows, a camera pixel pair on one lit object straddles one of the projector `columns`."""
    u = cap.proj_uv[..., 0]
    a, b = u[:, :-1], u[:, 1:]
    same = (cap.object_id[:, :-1] == cap.object_id[:, 1:]) & (cap.object_id[:, :-1] >= 0) & (np.abs(b - a) < 3)
    cols = np.sort(np.asarray(columns, float))
    ia = np.searchsorted(cols, np.where(same, a, 0))
    ib = np.searchsorted(cols, np.where(same, b, 0))
    return int(np.abs(ib - ia)[same].sum())


def score(cap: Capture, xy, u_decoded, points, *, tol_px: float = 2.0) -> dict:
    """Wrong decodes (truth column more than tol_px from the decoded one) and point errors (mm) vs truth."""
    ut, pt, oid = truth_at(cap, xy)
    known = np.isfinite(ut)
    wrong = known & (np.abs(ut - np.asarray(u_decoded)) > tol_px)
    right = known & ~wrong
    err = np.linalg.norm(np.asarray(points) - pt, axis=1)
    e = err[right]
    return {"decoded": int(len(ut)), "known": int(known.sum()), "wrong": int(wrong.sum()),
            "rms_mm": float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan"),
            "p99_mm": float(np.percentile(e, 99)) if len(e) else float("nan"),
            "max_mm": float(e.max()) if len(e) else float("nan"),
            "right_mask": right, "wrong_mask": wrong, "object": oid}


# ---- `stripeline oneshot render-procam` -------------------------------------------------------------------------

SCENES = {
    "demo": lambda: [Plane((0, 0, 720), (0.05, -0.1, -1), (0.8, 0.8, 0.8)), Sphere((-100, 40, 610), 60, (0.8, 0.8, 0.78)),
                     Box((115, 60, 620), (80, 70, 60), (0.2, -0.5, 0.1), (0.75, 0.78, 0.8)),
                     HandField(z0=660, centre=(10, -95), scale=0.7)],
    "plane": lambda: [Plane((0, 0, 650), (0.1, -0.15, -1), (0.8, 0.8, 0.8))],
    "sphere": lambda: [Plane((0, 0, 720), (0, 0, -1), (0.8, 0.8, 0.8)), Sphere((0, 0, 600), 70, (0.8, 0.8, 0.78))],
    "hand": lambda: [Plane((0, 0, 720), (0, 0, -1), (0.8, 0.8, 0.8)), HandField(z0=650, centre=(0, 0), scale=1.0)],
}


def step_parser():
    from stripeline.edge.oneshot.cli import size_arg, step_parser as make

    p = make("render-procam", "Render one camera and a projector from an OpenCV-style calibration: the "
                              "calibration (procam.yml), the projected pattern, the camera's captures and truth.")
    p.add_argument("--out", required=True, help="directory to write into")
    p.add_argument("--kind", choices=("transitions", "colour"), default="transitions",
                   help="transition-coded B(5,3) or colour De Bruijn B(6,3) stripes")
    p.add_argument("--scene", choices=sorted(SCENES), default="demo")
    p.add_argument("--size", type=size_arg, default=(640, 480), help="camera pixels (default 640x480)")
    p.add_argument("--ambient", type=finite_float(0.0, 1.0), default=0.02, help="ambient light, share of the projector's white")
    p.add_argument("--seed", type=int_range(0, 2**32 - 1), default=0)
    p.set_defaults(func=cmd_render_procam)
    return p


def cmd_render_procam(args) -> int:
    from pathlib import Path

    from stripeline.edge.oneshot.cli import OneshotUsageError, write_rgb
    from stripeline.edge.oneshot.pattern import debruijn_pattern
    from stripeline.edge.oneshot.procam import from_fields
    from stripeline.edge.oneshot.single import table_from_colours
    from stripeline.edge.oneshot.transitions import transition_pattern

    if not (0 <= args.ambient <= 1):
        raise OneshotUsageError(f"--ambient must be 0..1, got {args.ambient}")
    if not (64 <= args.size[0] <= 4096 and 48 <= args.size[1] <= 4096):
        raise OneshotUsageError(f"--size must be 64x48 .. 4096x4096, got {args.size[0]}x{args.size[1]}")
    rig = default_rig(tuple(args.size))
    if args.kind == "transitions":
        pat = transition_pattern()
    else:
        six = [(255, 255, 255), (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 0, 255), (255, 255, 0)]
        pat = debruijn_pattern(table_from_colours(six), n=3)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from_fields(rig, "truth").save(out / "procam.yml")
    scene = ProcamScene(SCENES[args.scene](), ambient=(args.ambient,) * 3, seed=args.seed)
    write_rgb(out / "pattern.png", pat.to_image())
    cap = render(rig, scene, pat.to_image())
    write_rgb(out / "cam.png", cap.image)
    write_rgb(out / "white.png", render(rig, scene, flat(rig, 255), with_truth=False, supersample=1).image)
    write_rgb(out / "off.png", render(rig, scene, flat(rig, 0), with_truth=False, supersample=1).image)
    np.savez_compressed(out / "truth.npz", points=cap.points.astype(np.float32), proj_uv=cap.proj_uv.astype(np.float32),
                        object_id=cap.object_id.astype(np.int16))
    print(f"wrote {out}/procam.yml, pattern.png, cam.png, white.png, off.png and truth.npz; try:\n"
          f"  stripeline oneshot {out}/cam.png --procam {out}/procam.yml --pattern {out}/pattern.png "
          f"--out {out}/cloud.ply --white {out}/white.png --off {out}/off.png")
    return 0

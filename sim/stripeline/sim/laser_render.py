"""Laser-line frames with ground truth: a light sheet over a moving belt of parts, seen through a real lens.

The sheet's rays run parallel inside the laser plane (a line generator far from the belt), each traced to
its first hit on the belt or a part (exact convex intersection); a lit point the camera cannot see (a part
in the way) is dropped, and the belt behind a part gets no light (laser shadow). Visible points are
projected through the calibration's distortion and splatted as pixel-integrated Gaussians with speckle,
so a column that straddles a step holds two half stripes, as on a real sensor. Black belt and black
parts (paper 001's worst case): the only contrast is the laser itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import erf

from stripeline.edge.calibration import Calibration
from stripeline.edge.laser.geometry import BeltMap


@dataclass(frozen=True)
class RenderOptions:
    """Optics and sensor. Grey levels are 8-bit DN."""

    laser_dn: float = 170.0  # peak of the stripe on a surface facing the laser squarely
    stripe_sigma_px: float = 1.3  # stripe half-width (Gaussian sigma) on the sensor
    reflectance_belt: float = 1.0  # relative to the parts; both black in the paper's set-up
    reflectance_part: float = 1.0
    ambient_dn: float = 8.0  # black belt under room light
    ambient_gradient_dn: float = 10.0  # a lamp to one side: a smooth ramp across the image
    speckle: float = 0.25  # contrast (std/mean) of laser speckle per sample
    noise_dn: float = 1.5  # read noise
    shot_gain: float = 0.08  # shot noise variance per DN of signal
    samples_per_px: int = 6  # sheet rays per pixel of belt, so steps split a column between surfaces
    top_mm: float = 80.0  # rays start this far above the belt (above every part)
    # 0: every pixel's read noise drawn afresh each frame. N > 0 (a live camera rendering at its frame rate): the
    # pixels no light reaches come from N dark frames drawn once (each used once in every N frames, in a fresh
    # order each round, never twice running), the lit ones are drawn afresh; the full frame's noise was most of a frame's cost, and the
    # simulated camera's CPU is no cost a station's board has (issue 16: it slowed the daemon beside it)
    dark_frames: int = 0


class LaserRenderer:
    """Renders the camera frame for a belt position; parts are PartSpec in belt-fixed map coordinates."""

    def __init__(self, calibration: Calibration, options: RenderOptions = RenderOptions()) -> None:
        self.calibration = calibration
        self.options = options
        self.belt_map = BeltMap(calibration)
        laser, belt = calibration.laser_plane, calibration.belt_plane
        # Laser line on the belt (camera frame): direction e, a point p0 on both planes.
        e = np.cross(laser.normal, belt.normal)
        e /= np.linalg.norm(e)
        a = np.vstack([laser.normal, belt.normal, e])
        p0 = np.linalg.solve(a, np.array([laser.d, belt.d, 0.0]))
        # Rays travel inside the sheet, downwards (against the belt normal).
        down = -belt.normal - (-belt.normal @ laser.normal) * laser.normal
        down /= np.linalg.norm(down)
        self.ray_dir_cam = down
        # Sample the line over the field of view (plus a margin), finely enough for `samples_per_px`.
        t = np.linspace(-1000, 1000, 4001)
        pts = p0 + t[:, None] * e
        uv = calibration.project(pts)
        width, height = calibration.image_size
        inside = (uv[:, 0] > -20) & (uv[:, 0] < width + 20) & (pts[:, 2] > 0)
        t0, t1 = t[inside].min() - 2, t[inside].max() + 2
        mm_per_px = np.median(np.abs(np.diff(t[inside]) / np.diff(uv[inside, 0])))
        n = int(np.ceil((t1 - t0) / mm_per_px * options.samples_per_px))
        ts = np.linspace(t0, t1, n)
        lift = options.top_mm / float(-(down @ belt.normal))  # distance along the ray to top_mm above the belt
        self.ray_origin_cam = p0 + ts[:, None] * e - lift * down
        self.mm_per_px = float(mm_per_px)
        ramp = np.linspace(0.0, 1.0, width)[None, :] * np.linspace(0.6, 1.0, height)[:, None]
        self.background = (options.ambient_dn + options.ambient_gradient_dn * ramp).astype(np.float32)
        self._dark: np.ndarray | None = None      # options.dark_frames' frames (N, H, W) uint8, drawn on first use
        self._dark_order: list[int] = []
        self._dark_last = -1                      # the dark frame the last frame used

    def trace(self, belt_position_mm: float, parts):
        """Lit, visible points for a belt position: (map points (N, 3), pixels (N, 2), brightness (N,))."""
        encoder = belt_position_mm / self.belt_map.mm_per_count
        origin = self.belt_map.to_map(self.ray_origin_cam, encoder)
        direction = np.repeat(self.belt_map.vector_to_map(self.ray_dir_cam[None]), len(origin), axis=0)
        t_hit = origin[:, 2] / -direction[:, 2]  # the belt, z = 0
        normal = np.tile([0.0, 0.0, 1.0], (len(origin), 1))
        reflect = np.full(len(origin), self.options.reflectance_belt)
        # Only parts the lit part of the sheet can reach (between the belt and top_mm) are traced.
        y_span = np.sort([origin[:, 1].min(), origin[:, 1].max(),
                          (origin + t_hit[:, None] * direction)[:, 1].min(), (origin + t_hit[:, None] * direction)[:, 1].max()])
        parts = [p for p in parts if p.bounds()[3] >= y_span[0] - 1 and p.bounds()[2] <= y_span[-1] + 1]
        for part in parts:
            t_in, _, n_in = part.ray_entry(origin, direction)
            nearer = t_in < t_hit
            t_hit = np.where(nearer, t_in, t_hit)
            normal = np.where(nearer[:, None], n_in, normal)
            reflect = np.where(nearer, self.options.reflectance_part, reflect)
        points = origin + t_hit[:, None] * direction
        # Camera occlusion: the segment from the lit point to the camera centre must be free.
        camera = self.belt_map.to_map(np.zeros((1, 3)), encoder)[0]
        towards = camera - points
        visible = np.ones(len(points), dtype=bool)
        for part in parts:
            # the segment is below the part's top only near the lit point: skip parts out of that reach
            y0, y1 = part.bounds()[2:]
            top = part.truth()["max_height_mm"]
            s_top = np.clip((top - points[:, 2]) / np.maximum(towards[:, 2], 1e-9), 0.0, 1.0)
            y_a, y_b = points[:, 1], points[:, 1] + s_top * towards[:, 1]
            near = (np.maximum(y_a, y_b) >= y0 - 1) & (np.minimum(y_a, y_b) <= y1 + 1)
            if not near.any():
                continue
            t_in, t_out, _ = part.ray_entry(points + 1e-6 * towards, towards)
            visible &= ~((t_in < 1.0) & (t_out > 1e-6))
        lambert = np.clip(normal @ -direction[0], 0.0, 1.0)
        points, lambert, reflect = points[visible], lambert[visible], reflect[visible]
        pixels = self.calibration.project(self.belt_map.from_map(points, encoder))
        return points, pixels, self.options.laser_dn * reflect * lambert

    def render(self, belt_position_mm: float, parts, rng: np.random.Generator | None = None, noise: bool = True):
        """The 8-bit frame (H, W) when the belt has travelled `belt_position_mm`."""
        if noise and self.options.dark_frames > 0:
            return self._render_on_dark(belt_position_mm, parts, rng if rng is not None else np.random.default_rng())
        image, _ = self.render_with_truth(belt_position_mm, parts, rng, noise)
        return image

    def _splat(self, belt_position_mm: float, parts, rng: np.random.Generator, noise: bool):
        """The stripe's light: each sample's image column and sub-pixel row, samples per column, and the
        flat pixel indices (row * W + column) with the DN each sample leaves there (inside the image)."""
        opt = self.options
        width, height = self.calibration.image_size
        _, pixels, brightness = self.trace(belt_position_mm, parts)
        # Each sample stands for the stretch of image columns it covers (half-way to its neighbours along
        # the line), so every surface keeps its own full brightness, also where two surfaces share a column.
        u = pixels[:, 0]
        du = np.empty_like(u)
        du[1:-1] = np.abs(u[2:] - u[:-2]) / 2
        du[0], du[-1] = np.abs(u[1] - u[0]), np.abs(u[-1] - u[-2])
        nominal = np.median(du) if len(du) else 0.0
        coverage = np.minimum(du, 2.0 * nominal)  # a jump at a step is not coverage
        col = np.rint(u).astype(np.int64)
        keep = (col >= 0) & (col < width) & (pixels[:, 1] > -10) & (pixels[:, 1] < height + 10) & (brightness > 0)
        col, v, b, coverage = col[keep], pixels[keep, 1], brightness[keep], coverage[keep]
        if noise and opt.speckle > 0:
            shape = 1.0 / opt.speckle ** 2
            b = b * rng.gamma(shape, 1.0 / shape, size=len(b))
        count = np.bincount(col, minlength=width).astype(float)
        weight = b * coverage
        sigma = opt.stripe_sigma_px
        reach = int(np.ceil(4 * sigma)) + 1
        rows = np.floor(v).astype(np.int64)[:, None] + np.arange(-reach, reach + 1)[None, :]
        s2 = np.sqrt(2.0) * sigma
        # pixel-integrated Gaussian, scaled so an unsplit stripe peaks at `weight` DN (each pixel's lower edge is
        # its upper neighbour's upper one: the error function once per edge)
        edges = erf((np.concatenate([rows[:, :1] - 0.5, rows + 0.5], axis=1) - v[:, None]) / s2)
        amount = 0.5 * (edges[:, 1:] - edges[:, :-1])
        amount *= (weight * sigma * np.sqrt(2 * np.pi))[:, None]
        inside = (rows >= 0) & (rows < height)
        return col, v, count, (rows * width + col[:, None])[inside], amount[inside]

    def _render_on_dark(self, belt_position_mm: float, parts, rng: np.random.Generator) -> np.ndarray:
        """render() with options.dark_frames: the stripe's pixels drawn as render_with_truth draws them (read
        and shot noise afresh), the rest taken from one of the pre-drawn dark frames."""
        opt = self.options
        width, height = self.calibration.image_size
        if self._dark is None:
            dark = self.background[None] + rng.standard_normal((opt.dark_frames, height, width), dtype=np.float32) \
                * np.float32(opt.noise_dn)
            self._dark = np.clip(np.rint(dark), 0, 255).astype(np.uint8)
        if not self._dark_order:
            order = list(rng.permutation(opt.dark_frames))
            if len(order) > 1 and order[-1] == self._dark_last:   # a round's first is not the last round's last
                order[-1], order[0] = order[0], order[-1]
            self._dark_order = order
        self._dark_last = self._dark_order.pop()
        image = self._dark[self._dark_last].copy().ravel()
        _, _, _, flat, amount = self._splat(belt_position_mm, parts, rng, True)
        if not len(flat):
            return image.reshape(height, width)
        # the stripe's band of rows only (a full frame's bincount costs as much as its noise did)
        lo = int(flat.min()) // width * width
        stripe = np.bincount(flat - lo, weights=amount).astype(np.float32)
        lit = np.flatnonzero(stripe > 0.01)
        at = lit + lo
        value = self.background.ravel()[at] + stripe[lit]
        value += rng.standard_normal(len(lit), dtype=np.float32) * np.float32(opt.noise_dn)
        value += rng.standard_normal(len(lit), dtype=np.float32) * np.sqrt(opt.shot_gain * stripe[lit])
        image[at] = np.clip(np.rint(value), 0, 255).astype(np.uint8)
        return image.reshape(height, width)

    def render_with_truth(self, belt_position_mm: float, parts, rng: np.random.Generator | None = None, noise: bool = True):
        """(frame, true stripe row per column: NaN where a column saw no light or two surfaces)."""
        rng = rng if rng is not None else np.random.default_rng()
        opt = self.options
        width, height = self.calibration.image_size
        col, v, count, flat, amount = self._splat(belt_position_mm, parts, rng, noise)
        stripe = np.bincount(flat, weights=amount, minlength=width * height).astype(np.float32)
        image = self.background.ravel() + stripe
        if noise:
            image += rng.standard_normal(image.shape, dtype=np.float32) * np.float32(opt.noise_dn)
            # shot noise only where there is light (the stripe covers a few percent of the frame)
            lit = np.flatnonzero(stripe > 0.01)
            image[lit] += rng.standard_normal(len(lit), dtype=np.float32) * np.sqrt(opt.shot_gain * stripe[lit])
        frame = np.clip(np.rint(image), 0, 255).astype(np.uint8).reshape(height, width)
        # Truth: mean sub-pixel row of the column's samples, if they agree (one surface).
        sum_v = np.bincount(col, weights=v, minlength=width)
        sum_v2 = np.bincount(col, weights=v * v, minlength=width)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_v = sum_v / count
            spread = np.sqrt(np.maximum(sum_v2 / count - mean_v ** 2, 0.0))
        truth = np.where((count >= max(1, opt.samples_per_px // 2)) & (spread < 0.5), mean_v, np.nan)
        return frame, truth

"""The colour head's one shot per part: image -> decoded edges -> belt-frame points -> height map -> measurements.

The image is decoded by the one-camera transition decoder (stripeline.edge.oneshot.single), triangulated with
tabled column planes (triangulate.py), moved into the laser head's map frame by the rig-to-belt transform
(rig.py), rasterised onto the laser map's grid (raster.py) and measured by the laser head's own code
(stripeline.edge.parts.segment and .measure), so both heads' figures mean the same.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import StripelineError
from ..laser.scan import HeightMap
from ..oneshot.single import decode_edges, find_edges, normalise, transform
from ..oneshot.transitions import NO_CHANGE, TransitionPattern
from ..parts.measure import measure
from ..parts.segment import Region, SegmentParams, segment
from .raster import MapLookup, fill_rows, grid, rasterise
from .rig import ColourRig
from .triangulate import TablePlanes

REASONS = ("covered", "no_pattern", "no_part")
COARSE_ROWS = 3  # the coarse pass reads every third camera row (0.84 mm on the belt at the demo's size)


class ColourError(StripelineError):
    """Bad input to the colour head (image, count, settings); the message says what is wrong and what to do."""


@dataclass(frozen=True)
class ColourParams:
    """How one shot is turned into a measured part."""

    window_mm: float = 90.0  # the height map's extent along the belt, centred on the part
    max_height_mm: float = 40.0  # the tallest part: the image region decoded covers it
    margin_px: int = 16  # around that region (the decoder reads windows of neighbouring edges)
    dark_level: float = 14.0  # brightest 1 % of the image below this (counts): nothing lit, the lens covered
    min_points: int = 300  # fewer decoded edges: the pattern was not seen (flash failed, projector off)
    max_residual_px: float = 0.05  # triangulated point off its projector column by more: dropped
    max_slope: float = 3.0  # dz/dx between neighbouring edges beyond this: a step, not one surface
    cloud_points: int = 4000  # the decimated cloud's size (published)

    def check(self) -> "ColourParams":
        for name, lo, hi in (("window_mm", 5.0, 2000.0), ("max_height_mm", 1.0, 1000.0), ("dark_level", 0.0, 255.0),
                             ("max_residual_px", 1e-4, 10.0), ("max_slope", 0.1, 100.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ColourError(f"ColourParams.{name} must be a number {lo:g}..{hi:g}, got {v!r}")
        for name, lo, hi in (("margin_px", 0, 512), ("min_points", 1, 10**7), ("cloud_points", 1, 10**6)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi):
                raise ColourError(f"ColourParams.{name} must be a whole number {lo}..{hi}, got {v!r}")
        return self


@dataclass
class ColourResult:
    """One shot's outcome: a measured part, or the reason nothing usable was seen."""

    ok: bool
    reason: str | None  # None when ok; else one of REASONS
    message: str  # one line for people: what was seen, what to check
    fire_count: int
    part_y_mm: float
    measurements: dict | None = None  # stripeline.edge.parts.measure.measure()'s dict
    heightmap: HeightMap | None = None
    region: Region | None = None
    cloud: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))  # map frame, decimated
    points: int = 0  # decoded, triangulated edge points
    hit_rate: float = 0.0  # decoded share of the edges expected over the part's footprint
    decoded_share: float = 0.0  # decoded share of the edges the image showed
    times_s: dict = field(default_factory=dict)


class ColourHead:
    """Turns the colour head's images into measured parts on the laser map's grid."""

    def __init__(self, rig: ColourRig, pattern: TransitionPattern, *, pitch_mm: float, x_range: tuple | None = None,
                 params: ColourParams = ColourParams(), segmentation: SegmentParams = SegmentParams()):
        if not isinstance(rig, ColourRig):
            raise ColourError("rig must be a ColourRig (stripeline.edge.colour.rig; from the calibration's 'colour_head')")
        if not isinstance(pattern, TransitionPattern):
            raise ColourError("the colour head decodes transition-coded stripes: give a TransitionPattern "
                              "(stripeline.edge.oneshot.transitions.transition_pattern() or load_pattern(png))")
        pw, ph = rig.procam.projector.size
        if (pattern.width, pattern.height) != (pw, ph):
            raise ColourError(f"the pattern is {pattern.width}x{pattern.height} px, the head's projector {pw}x{ph}: "
                              f"give the image the projector shows")
        if not (isinstance(pitch_mm, (int, float)) and math.isfinite(pitch_mm) and 0.01 <= pitch_mm <= 10):
            raise ColourError(f"pitch_mm must be a number 0.01..10 mm (the laser map's pitch), got {pitch_mm!r}")
        if x_range is not None:
            try:
                lo, hi = (float(v) for v in x_range)
            except (TypeError, ValueError):
                raise ColourError(f"x_range must be (x_min, x_max) mm, got {x_range!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ColourError(f"x_range must be two finite numbers, x_min < x_max, got {x_range!r}")
            x_range = (lo, hi)
        self.rig, self.pattern, self.pitch = rig, pattern, float(pitch_mm)
        self.params, self.segmentation = params.check(), segmentation
        self.planes = TablePlanes(rig.procam, pattern.edges - 0.5)  # continuous columns -> OpenCV pixels
        self._black = ~pattern.bits.astype(bool).any(axis=1)  # per stripe: the projector shows black there
        # shadows fall away from the projector: along the image's x, the side the projector is not on
        self._shadow_dx = -1 if rig.procam.projector_centre[0] > 0 else 1
        self.size = rig.procam.camera.size
        self.x_limits = self._view_x(x_range)

    # ---- geometry of the view ------------------------------------------------------------------------------

    def _lookup(self, fire_count: float) -> MapLookup:
        R, t = self.rig.map_pose(fire_count)
        cam = self.rig.procam.camera
        return MapLookup(cam.K, cam.dist, R, t)

    def _view_x(self, x_range):
        """The map x the camera sees on the belt (within the laser's grid when given)."""
        w, h = self.size
        edge = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1], [0, h / 2], [w - 1, h / 2]], float)
        rays = self.planes.rays(edge) @ self.rig.rotation.T
        t = self.rig.translation
        s = -t[2] / np.where(np.abs(rays[:, 2]) > 1e-9, rays[:, 2], -1e-9)
        xs = t[0] + s * rays[:, 0]
        lo, hi = float(np.min(xs)), float(np.max(xs))
        if x_range is not None:
            lo, hi = max(lo, x_range[0]), min(hi, x_range[1])
            if lo >= hi:
                raise ColourError(f"the colour head sees map x {np.min(xs):.0f}..{np.max(xs):.0f} mm, none of the laser "
                                  f"map's {x_range[0]:.0f}..{x_range[1]:.0f}: check the rig-to-belt calibration")
        return lo, hi

    def axis_y(self, fire_count: float) -> float:
        """Map y under the head's optical axis at this count: a part centred there is what the shot is for."""
        return self.rig.axis_y0() + float(fire_count) * self.rig.mm_per_count_y

    def _roi(self, lookup: MapLookup, xs, ys):
        w, h = self.size
        X, Y = np.meshgrid([xs[0], xs[-1]], [ys[0], ys[-1]])
        us, vs = [], []
        for z in (0.0, self.params.max_height_mm):
            u, v = lookup.pixels(X.astype(float), Y.astype(float), np.full(X.shape, z))
            us.append(u.ravel())
            vs.append(v.ravel())
        u, v = np.concatenate(us), np.concatenate(vs)
        m = self.params.margin_px
        c0, c1 = int(max(0, np.floor(u.min()) - m)), int(min(w, np.ceil(u.max()) + m + 1))
        r0, r1 = int(max(0, np.floor(v.min()) - m)), int(min(h, np.ceil(v.max()) + m + 1))
        return r0, r1, c0, c1

    # ---- one shot ------------------------------------------------------------------------------------------

    def _check_image(self, image) -> np.ndarray:
        w, h = self.size
        if not isinstance(image, np.ndarray):
            raise ColourError(f"the colour image must be a numpy array (H, W, 3) uint8, got {type(image).__name__}")
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ColourError(f"the colour image must be 8-bit RGB (H, W, 3) uint8, got shape {image.shape} {image.dtype}")
        if image.shape[:2] != (h, w):
            raise ColourError(f"the colour image is {image.shape[1]}x{image.shape[0]} px, the head's calibrated camera "
                              f"{w}x{h}: check the camera's mode or the calibration")
        return image

    def process(self, image: np.ndarray, fire_count: int, *, part_y_mm: float | None = None,
                segmentation: SegmentParams | None = None) -> ColourResult:
        """Measure the part in one shot taken at `fire_count` (the CAPTURE event's count)."""
        t0 = time.perf_counter()
        image = self._check_image(image)
        if isinstance(fire_count, bool) or not isinstance(fire_count, (int, np.integer)):
            raise ColourError(f"fire_count must be a whole encoder count, got {fire_count!r}")
        if abs(int(fire_count)) > 2**62:
            raise ColourError(f"fire_count {fire_count} is out of range (a 64-bit encoder count)")
        fire_count = int(fire_count)
        y_c = self.axis_y(fire_count) if part_y_mm is None else part_y_mm
        if not (isinstance(y_c, (int, float)) and math.isfinite(y_c)):
            raise ColourError(f"part_y_mm must be a finite number (map y of the part's centre), got {part_y_mm!r}")
        p, seg = self.params, segmentation or self.segmentation
        half = 0.5 * p.window_mm
        xs = grid(self.x_limits[0], self.x_limits[1], self.pitch)
        ys = grid(y_c - half, y_c + half, self.pitch)
        lookup = self._lookup(fire_count)
        r0, r1, c0, c1 = self._roi(lookup, xs, ys)
        result = ColourResult(False, None, "", fire_count, float(y_c))
        if r1 - r0 < 8 or c1 - c0 < 16:
            result.reason, result.message = "no_part", "the part's place on the belt is outside the colour head's view"
            return result
        crop = image[r0:r1, c0:c1]
        bright = float(np.percentile(crop[::4, ::4].max(axis=2), 99))  # a sample: the share, not the place
        if bright < p.dark_level:
            result.reason = "covered"
            result.message = (f"colour head: image dark (brightest 1 % at {bright:.0f} counts < {p.dark_level:g}): lens "
                              f"covered, or neither the projector nor the room lit the belt")
            result.times_s = {"total": time.perf_counter() - t0}
            return result
        # decode
        norm, valid = normalise(crop)
        edges = find_edges(norm, valid, local=True)
        edges = decode_edges(edges, self.pattern, crop.shape[:2])
        t1 = time.perf_counter()
        found_row = edges.row + r0
        found_x = edges.x + c0
        dec = edges.index >= 0
        readable = int(np.count_nonzero(edges.code != NO_CHANGE))
        result.decoded_share = float(dec.sum() / max(readable, 1))
        row, x, k = found_row[dec], found_x[dec], edges.index[dec]
        result.points = int(len(row))
        if len(row) < p.min_points:
            result.reason = "no_pattern"
            result.message = (f"colour head: only {len(row)} stripe edges decoded (< {p.min_points}; image lit, "
                              f"brightest 1 % at {bright:.0f} counts): the projector did not flash, or the pattern is "
                              f"out of view")
            result.times_s = {"decode": t1 - t0, "total": time.perf_counter() - t0}
            return result
        lit = np.zeros(image.shape[:2], np.uint8)
        lit[r0:r1, c0:c1] = np.maximum(np.maximum(crop[..., 0], crop[..., 1]), crop[..., 2])
        fill = dict(shadow_dx=self._shadow_dx, brightness=lit, dark=0.15 * bright, black=self._black,
                    max_slope=p.max_slope)
        # Coarse pass (every COARSE_ROWS-th camera row, cells of 4 x the pitch) over the window: where something
        # stands above the belt.  Then the rows and cells over that only, at the pitch (the laser map's cells).
        on_c = row % COARSE_ROWS == 0
        pts_c, mp_c, keep_c = self._points(row[on_c], x[on_c], k[on_c], fire_count)
        f_c = found_row % COARSE_ROWS == 0
        w, h = self.size
        zimg_c = fill_rows((h // COARSE_ROWS + 1, w), row[on_c][keep_c] // COARSE_ROWS, x[on_c][keep_c], mp_c[:, 2],
                           k[on_c][keep_c], found_row[f_c] // COARSE_ROWS, found_x[f_c], x_mm=mp_c[:, 0],
                           **(fill | {"brightness": lit[::COARSE_ROWS]}))
        t2 = time.perf_counter()
        coarse = 4 * self.pitch
        xs_c, ys_c = grid(xs[0], xs[-1], coarse), grid(ys[0], ys[-1], coarse)
        zc, _ = rasterise(zimg_c, lookup, xs_c, ys_c, row_step=COARSE_ROWS)
        with np.errstate(invalid="ignore"):
            above = np.nan_to_num(zc, nan=0.0) > 0.5 * seg.threshold_mm
        rr, cc = np.nonzero(above)
        if len(rr) == 0:
            result.cloud = _decimate(mp_c, p.cloud_points)
            result.reason = "no_part"
            result.message = (f"colour head: {len(row)} edges decoded, nothing stands {seg.threshold_mm:g} mm above "
                              f"the belt near y = {y_c:.1f} mm")
            result.times_s = {"decode": t1 - t0, "triangulate": t2 - t1, "raster": time.perf_counter() - t2,
                              "total": time.perf_counter() - t0}
            return result
        pad = seg.padding_mm + 2 * coarse + 1.0
        xs = grid(xs_c[cc.min()] - pad, xs_c[cc.max()] + pad, self.pitch, (xs[0], xs[-1]))
        ys = grid(ys_c[rr.min()] - pad, ys_c[rr.max()] + pad, self.pitch, (ys[0], ys[-1]))
        top = float(np.nanmax(zc)) + 1.0
        v_lo, v_hi, u_lo, u_hi = self._rows_over(lookup, xs, ys, top)
        # the fine pass's rows: those the cells' look-ups reach (the coarse rows among them are done)
        on_f = (row >= v_lo) & (row <= v_hi)
        new = on_f & ~on_c
        pts_n, mp_n, keep_n = self._points(row[new], x[new], k[new], fire_count)
        sel_c = (row[on_c][keep_c] >= v_lo) & (row[on_c][keep_c] <= v_hi)
        r_f = np.concatenate([row[on_c][keep_c][sel_c], row[new][keep_n]])
        x_f = np.concatenate([x[on_c][keep_c][sel_c], x[new][keep_n]])
        k_f = np.concatenate([k[on_c][keep_c][sel_c], k[new][keep_n]])
        mp_f = np.concatenate([mp_c[sel_c], mp_n])
        order = np.lexsort((x_f, r_f))
        r_f, x_f, k_f, mp_f = r_f[order], x_f[order], k_f[order], mp_f[order]
        f_f = (found_row >= v_lo) & (found_row <= v_hi)
        zimg = fill_rows((h, w), r_f, x_f, mp_f[:, 2], k_f, found_row[f_f], found_x[f_f], x_mm=mp_f[:, 0],
                         columns=(u_lo, u_hi), **fill)
        result.cloud = _decimate(np.concatenate([mp_c, mp_n]), p.cloud_points)
        row, x = r_f, x_f
        z, pix = rasterise(zimg, lookup, xs, ys)
        hm = HeightMap(z, float(xs[0]), float(ys[0]), (self.pitch, self.pitch))
        result.heightmap = hm
        t3 = time.perf_counter()
        regions = segment(hm, seg)
        if not regions:
            result.reason = "no_part"
            result.message = (f"colour head: {result.points} edges decoded, nothing stands {seg.threshold_mm:g} mm above the "
                              f"belt near y = {y_c:.1f} mm")
            result.times_s = {"decode": t1 - t0, "triangulate": t2 - t1, "raster": t3 - t2,
                              "total": time.perf_counter() - t0}
            return result
        region = min(regions, key=lambda r: _distance(r, hm, y_c))
        m = measure(hm, region)
        result.ok, result.measurements, result.region = True, m, region
        result.hit_rate = self._hit_rate(hm, region, lookup, pix, row, x)
        result.message = (f"colour head: {m['max_height_mm']:.2f} mm high, {m['volume_mm3']:.0f} mm3, hit rate "
                          f"{result.hit_rate:.0%}")
        t4 = time.perf_counter()
        result.times_s = {"decode": t1 - t0, "triangulate": t2 - t1, "raster": t3 - t2, "measure": t4 - t3,
                          "total": t4 - t0}
        return result

    def _points(self, row, x, k, fire_count):
        """Camera points, map points and the kept mask of decoded edges (off their column by more: dropped)."""
        pts, res = self.planes.triangulate_edges(row, x, k)
        keep = res <= self.params.max_residual_px
        return pts[keep], self.rig.to_map(pts[keep], fire_count), keep

    def _rows_over(self, lookup: MapLookup, xs, ys, top: float) -> tuple[int, int, int, int]:
        """The camera rows and columns the map cells xs x ys see between the belt and `top` (with a margin)."""
        X, Y = np.meshgrid([xs[0], xs[len(xs) // 2], xs[-1]], [ys[0], ys[len(ys) // 2], ys[-1]])
        uv = [lookup.pixels(X.astype(float), Y.astype(float), np.full(X.shape, z)) for z in (0.0, top)]
        u = np.concatenate([a[0].ravel() for a in uv])
        v = np.concatenate([a[1].ravel() for a in uv])
        return (int(np.floor(v.min())) - 3, int(np.ceil(v.max())) + 3, int(np.floor(u.min())) - 3,
                int(np.ceil(u.max())) + 3)

    def _hit_rate(self, hm: HeightMap, region: Region, lookup: MapLookup, pix, row, x) -> float:
        """Decoded edges over the footprint / the pattern's edges that fall on it, camera row by camera row."""
        zz = region.patch(hm)
        mask = region.mask
        yy, xx = np.meshgrid(hm.ys[region.rows], hm.xs[region.cols], indexing="ij")
        X, Y = xx[mask], yy[mask]
        Z = np.nan_to_num(zz[mask].astype(np.float64), nan=0.0)
        u, v = pix[0][region.rows, region.cols][mask], pix[1][region.rows, region.cols][mask]
        # the footprint cells' projector columns (through the rig: camera frame, then the projector's model)
        t = lookup.t
        cam = transform(np.column_stack([X - t[0], Y - t[1], Z - t[2]]), lookup.Rt)  # R^T (X - t), one core
        pu = self.planes.project(cam)[:, 0]
        r = np.rint(v).astype(np.int64)
        ok = np.isfinite(pu) & (r >= 0) & (r < self.size[1])
        r, u, pu = r[ok], u[ok].astype(np.float64), pu[ok]
        if len(r) == 0:
            return 0.0
        order = np.argsort(r, kind="stable")
        r, u, pu = r[order], u[order], pu[order]
        rows, start = np.unique(r, return_index=True)
        umin, umax = np.minimum.reduceat(pu, start), np.maximum.reduceat(pu, start)
        xmin, xmax = np.minimum.reduceat(u, start), np.maximum.reduceat(u, start)
        cols = self.planes.columns
        expected = int((np.searchsorted(cols, umax, side="right") - np.searchsorted(cols, umin)).sum())
        # decoded edges on those rows within the footprint's span
        pos = np.searchsorted(rows, row)
        on = (pos < len(rows)) & (rows[np.minimum(pos, len(rows) - 1)] == row)
        pi = np.minimum(pos[on], len(rows) - 1)
        got = int(np.count_nonzero((x[on] >= xmin[pi] - 0.5) & (x[on] <= xmax[pi] + 0.5)))
        return float(min(1.0, got / expected)) if expected else 0.0


def _decimate(points: np.ndarray, n: int) -> np.ndarray:
    step = max(1, int(math.ceil(len(points) / n)))
    return points[::step].astype(np.float32)


def _distance(region: Region, hm: HeightMap, y: float) -> float:
    rows, cols = np.nonzero(region.mask)
    cy = float(hm.ys[region.rows][rows].mean())
    cx = float(hm.xs[region.cols][cols].mean())
    return abs(cy - y) + 0.25 * abs(cx)

"""A part's measurements on its fitted top: heights, top range and slope (with uncertainties), volume, area.

The top surface is the footprint eroded by TOP_INSET_MM (edge cells mix wall, belt and top); a plane is
fitted to it robustly (least squares, cells further than 3 robust sigmas from the plane dropped, refitted).
A top a quadratic departs from by less than PLANAR_RMS_MM (curvature(): its shape beyond the plane, the noise
averaged out) is planar ("top_model": "plane"): its maximum height
and its range are the plane's over the footprint's outline, the true rim (the outermost footprint cells on
the plane, a quarter cell further out along the tilt), each with a standard uncertainty from the
fit's covariance and the outline's half-cell quantisation; at a corner of straight edges (rim.corner), the
plane where they meet; where the profiles saw a wall facing the light
below the top (rim.py), the plane at that wall's y, where the outline stops short of it; a round rim's end in laser
shadow (the map's step split there is half a frame's sweep uncertain), the plane on the circle its seen sides draw,
placed by the top samples inside it (rim.shadow_circle). Any other top ("top_model": "robust", domes)
keeps robust statistics: as range, where a sphere explains the top, the maximum less the sphere's height on the
outline of the cells on it (a dome's wall top, a cap's rim), else the 1st-99th percentile range of the top; as maximum the apex of a quadratic
fitted to the top's highest millimetre (fit_apex; the maximum after a 3x3 mean where that is no cap: the
largest of many noisy means reads high); their uncertainties are the fit's and the top's noise. A curved top's flank past the terminator (laser shadow,
camera occlusion: no profile saw it) is carried over by its fitted sphere down to the rim, inside the circle its
seen rim draws and under the light that passed there (flank.py, given the scan's profiles and sheet); footprint
and volume include it, and flank_area_mm2 / flank_volume_mm3 / flank_area_sd_mm2 say how much and how sure.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from ..laser.scan import HeightMap
from .flank import extend_flank, sphere_height, top_sphere
from .rim import ROUND_REACH, corner, shadow_circle, wall_points
from .segment import Region, SegmentParams

# A part's top surface is its footprint shrunk by an inset, so edge cells (a mix of wall, belt and top, and
# laser-shadow fringes) do not count as top. Two uses, two insets:
# - the recipe's top_range_mm and slope_deg (here): the spread is read over the top itself, so every
#   millimetre of inset shortens it on a sloped top; the 1st-99th percentile range already ignores the few
#   mixed cells left, so the inset stays narrow (about three cells at 0.21 mm).
TOP_INSET_MM = 0.6
# - the classifier's shape features (stripeline.edge.learn.features: the top's plane and its RMS
#   residual): an RMS has no such trimming, and a ring of mixed rim cells would read as curvature; the
#   spread it takes from that plane is the plane's over the whole footprint, so a wider inset only leaves
#   fewer cells to fit.
SHAPE_TOP_INSET_MM = 1.5
PLANAR_RMS_MM = 0.12  # most a quadratic may depart from a planar top's plane (curvature(): a cap of sagitta 0.4 mm)
PLANAR_INLIERS = 0.9  # share of the top's cells the robust plane keeps
CURVATURE_CELLS = 3000


def _eroded(a: np.ndarray, iterations: int = 1, *, square: bool = False) -> np.ndarray:
    """scipy.ndimage.binary_erosion(a, iterations=iterations) (iterations >= 1) with its default cross (square: the
    3 x 3 square) and border 0, by shifted views: the same cells, without its per-call cost (issue 16's cut)."""
    out = np.asarray(a, dtype=bool)
    if not out.size:
        return out.copy()
    for _ in range(iterations):
        e = out.copy()
        e[1:] &= out[:-1]
        e[:-1] &= out[1:]
        e[:, 1:] &= out[:, :-1]
        e[:, :-1] &= out[:, 1:]
        if square:
            e[1:, 1:] &= out[:-1, :-1]
            e[1:, :-1] &= out[:-1, 1:]
            e[:-1, 1:] &= out[1:, :-1]
            e[:-1, :-1] &= out[1:, 1:]
        # beyond the border is 0: a cell on it always has a neighbour off
        e[0], e[-1], e[:, 0], e[:, -1] = False, False, False, False
        out = e
    return out


def _filled(z: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Heights on the footprint with unseen cells given their nearest seen neighbour's height."""
    seen = np.isfinite(z) & mask
    if seen.all() or not seen.any():
        return np.where(seen, z, 0.0)
    _, (ri, ci) = ndimage.distance_transform_edt(~seen, return_indices=True)
    return z[ri, ci]


def measure(heightmap: HeightMap, region: Region, *, profiles=None, sheet_s: float | None = None,
            edge_mm: float = SegmentParams.edge_mm) -> dict:
    """The issue's measurements (mm, mm^2, mm^3, degrees) for one segmented part.

    profiles, sheet_s: ScanBuilder.profile_spans() of the map and ScanBuilder.sheet_s (which cells a profile
    saw, and where the light passed: a curved top's flank past its terminator is carried over, flank.py; without
    them it is not); edge_mm: the segmentation's rim height (the footprint's edge).
    """
    px, py = heightmap.pitch
    z = region.patch(heightmap).astype(np.float64)
    mask = region.mask
    if region.carried is not None:  # the belt level a step's lower side gave them is not what stands there
        z[region.carried] = np.nan
    rows = heightmap.ys[region.rows]
    cols = heightmap.xs[region.cols]
    yy, xx = np.meshgrid(rows, cols, indexing="ij")
    cell = px * py
    filled = _filled(z, mask)
    heights = filled[mask]
    footprint = float(mask.sum() * cell)
    volume = float(np.clip(heights, 0.0, None).sum() * cell)
    flank = None

    inset = max(1, int(round(TOP_INSET_MM / min(px, py))))
    top = _eroded(mask, inset, square=True) & np.isfinite(z)
    if top.sum() < 6:  # a tiny part: use what there is
        top = mask & np.isfinite(z)
    tz, tx, ty = z[top], xx[top], yy[top]
    coef, inliers, rms, cov = fit_plane(tx, ty, tz)
    slope = math.degrees(math.atan(math.hypot(coef[1], coef[2])))

    # planar: what a curved surface would add to the plane (the quadratic's departure from it, curvature()) stays
    # within PLANAR_RMS_MM, bar a few stray cells. Not the residual's RMS itself: that is the top's noise too, and a
    # dark, noisy planar top (seed 1026's wedge: RMS 0.137 mm, a quadratic adds 0.005 mm) read as curved
    if curvature(tx, ty, tz, coef) <= PLANAR_RMS_MM and inliers >= PLANAR_INLIERS:
        model = "plane"
        gx, gy = coef[1], coef[2]
        plane_rows = np.column_stack([np.ones(mask.sum()), xx[mask] - tx.mean(), yy[mask] - ty.mean()])
        # The outline: a footprint cell is one whose centre lies on the part, so the outermost cell centre
        # along the tilt lies 0 to 1 cell inside the rim: half a cell for a straight edge across the tilt,
        # next to nothing for a round rim (lattice points crowd along a curve's extreme). A quarter cell,
        # the middle of the two, is within a quarter cell (times the slope) of either.
        half = 0.25 * (abs(gx) * px + abs(gy) * py)
        at = plane_rows @ coef
        # the outline is that of the footprint cells on the plane (within 3 residual RMS): a cell beyond
        # the rim that a step left with the rim sample's height (the one wrong column) sits below the
        # plane by slope x cell, so it drops out where it would matter
        with np.errstate(invalid="ignore"):
            on_plane = np.isfinite(z[mask]) & (np.abs(z[mask] - at) <= max(3.0 * rms, 0.02))
        pool = np.flatnonzero(on_plane) if on_plane.sum() >= 10 else np.arange(len(at))
        hi_i, lo_i = int(pool[np.argmax(at[pool])]), int(pool[np.argmin(at[pool])])
        max_height = float(at[hi_i] + half)
        top_range = float(at[hi_i] - at[lo_i] + 2 * half)
        # At a corner the outermost cell lies further in than that (up to a cell diagonal, more where corner cells
        # mix two walls and leave the plane): where the outline's edges either side are straight, the plane at
        # the point where they meet (rim.corner). The edges are those of the cells on the plane (a cell the map
        # carried past a rim, below or above the plane, would move its line out).
        flat = np.zeros(mask.shape, bool)
        rr, cc = np.nonzero(mask)
        flat[rr[pool], cc[pool]] = True
        edge = flat & ~_eroded(flat)
        bx, by = xx[edge], yy[edge]
        mx, my = xx[rr, cc], yy[rr, cc]
        low = max_height - top_range
        for sign, i in ((1.0, hi_i), (-1.0, lo_i)):
            c = corner(float(mx[i]), float(my[i]), (sign * gx, sign * gy), bx, by, (px, py))
            if c is not None:
                h_c = float(coef[0] + gx * (c[0] - tx.mean()) + gy * (c[1] - ty.mean()))
                if sign > 0:
                    max_height = max(max_height, h_c)
                else:
                    low = min(low, h_c)
        # A round rim's end in laser shadow (the map's step split, half a frame's sweep uncertain there): the circle
        # the seen sides draw, placed along the belt by the top samples inside it (rim.shadow_circle), where its
        # extreme along the tilt lies in the arc those samples cover
        t = math.hypot(gx, gy)
        if profiles is not None and sheet_s is not None and abs(gx) <= ROUND_REACH * t and t > 0:
            mx, my = float(tx.mean()), float(ty.mean())
            circle = shadow_circle(lambda x, y: coef[0] + gx * (x - mx) + gy * (y - my), region.cols,
                                   cols, rows, mask, profiles, sheet_s=sheet_s, tolerance_mm=max(3.0 * rms, 0.02),
                                   edge_mm=edge_mm, pitch=(px, py))
            if circle is not None:
                ccx, ccy, cr = circle
                c_at = float(coef[0] + gx * (ccx - mx) + gy * (ccy - my))
                shadow = 1.0 if sheet_s < 0 else -1.0
                if shadow * gy < 0:  # the top falls towards the shadow: its low end is there
                    low = c_at - t * cr
                else:
                    max_height = c_at + t * cr
        top_range = max_height - low
        # uncertainty: the fit's prediction at the rim point, and the outline's quantisation (uniform over
        # one cell along the tilt: sd = cell / sqrt(12), times the slope)
        quant = 2 * half / math.sqrt(12.0)
        var_hi = float(plane_rows[hi_i] @ cov @ plane_rows[hi_i])
        var_lo = float(plane_rows[lo_i] @ cov @ plane_rows[lo_i])
        diff = plane_rows[hi_i] - plane_rows[lo_i]
        max_sd = math.sqrt(var_hi + quant ** 2)
        range_sd = math.sqrt(max(float(diff @ cov @ diff), 0.0) + 2 * quant ** 2)
        # A rim on a wall facing the light stands right above the wall's samples (rim.py): the map's outline
        # stops short of it by up to a frame's sweep, the wall's y does not. Its sd: the fit's there and the
        # wall's y within a cell (sd cell / sqrt 12) times the slope along the belt.
        if profiles is not None:
            def plane_at(x, y):
                return coef[0] + gx * (x - tx.mean()) + gy * (y - ty.mean())

            # only columns whose outline comes within WALL_REACH_MM x the slope of the highest rim can hold it
            col_top = np.full(mask.shape[1], -np.inf)
            np.maximum.at(col_top, np.nonzero(mask)[1], at)
            near = np.flatnonzero(col_top >= max_height - WALL_REACH_MM * abs(gy) - 2 * half)
            wx, wy = wall_points(plane_at, region.cols, cols, rows, mask, profiles, edge_mm=edge_mm,
                                 below_mm=max(3.0 * rms, 0.3),
                                 within=(int(near[0]), int(near[-1]) + 1) if near.size else (0, 0))
            if len(wx):
                w_at = plane_at(wx, wy)
                k = int(np.argmax(w_at))
                if w_at[k] > max_height:
                    low = max_height - top_range
                    max_height = float(w_at[k])
                    top_range = max_height - low
                    row_w = np.array([1.0, wx[k] - tx.mean(), wy[k] - ty.mean()])
                    wall_q = abs(gy) * py / math.sqrt(12.0)
                    max_sd = math.sqrt(max(float(row_w @ cov @ row_w), 0.0) + wall_q ** 2)
                    diff = row_w - plane_rows[lo_i]
                    range_sd = math.sqrt(max(float(diff @ cov @ diff), 0.0) + wall_q ** 2 + quant ** 2)
    else:
        model = "robust"
        lo, hi = np.percentile(tz, [1, 99])
        top_range = float(hi - lo)
        weight = top.astype(np.float64)
        num = ndimage.uniform_filter(np.where(top, z, 0.0), 3, mode="constant")
        den = ndimage.uniform_filter(weight, 3, mode="constant")
        smooth = np.where(top & (den > 0.5), num / np.maximum(den, 1e-9), -np.inf)
        max_height = float(smooth.max()) if np.isfinite(smooth.max()) else float(tz.max())
        # the top's own noise: neighbouring cells' differences (curvature cancels to first order)
        noise = _cell_noise(z, top)
        max_sd = noise / 3.0  # a 3x3 mean
        range_sd = math.sqrt(2.0) * noise
        # The largest of many noisy means reads high (by ~2 sd of a 3x3 mean, more where the camera's column
        # noise lines up): the apex of a quadratic fitted round the top's highest region is not biased so.
        apex = fit_apex(xx, yy, z, top, max_height)
        if apex is not None:
            max_height, max_sd = apex
        # a curved top's far flank past the terminator: the top's sphere carried down to the rim (flank.py)
        # over a box grown by FLANK_REACH_MM (the region's own padding is a couple of millimetres)
        sphere = top_sphere(z, top, xx, yy)
        if sphere is not None:
            with np.errstate(invalid="ignore"):
                on_sphere = mask & (np.abs(z - sphere_height(sphere[0], xx, yy)) <= 3.0 * max(sphere[2], 0.02))
            outline = (on_sphere, xx, yy)
        if profiles is not None and sheet_s is not None:
            grown = _grown(heightmap, region, FLANK_REACH_MM)
            r0, c0 = region.rows.start - grown.rows.start, region.cols.start - grown.cols.start
            inner = (slice(r0, r0 + mask.shape[0]), slice(c0, c0 + mask.shape[1]))
            gz = grown.patch(heightmap).astype(np.float64)
            if region.carried is not None:
                gz[inner][region.carried] = np.nan
            g_top = np.zeros(grown.mask.shape, bool)
            g_top[inner] = top
            g_rows, g_cols = heightmap.ys[grown.rows], heightmap.xs[grown.cols]
            gyy, gxx = np.meshgrid(g_rows, g_cols, indexing="ij")
            flank = extend_flank(gz, grown.mask, g_top, gxx, gyy, grown.cols, profiles, sheet_s=sheet_s,
                                 edge_mm=edge_mm, cell_mm2=cell, pitch_mm=min(px, py), fit=sphere)
            if flank is not None and sphere is not None:
                g_on = flank.added.copy()
                g_on[inner] |= on_sphere
                outline = (g_on, gxx, gyy)
        # A top's range is over the whole footprint: a curved top falls towards its rim past where the inset top
        # ends, so where a sphere explains the top its range ends at the sphere's height on the outline of the
        # cells on it (and of the flank it was carried over): a dome's wall top (past it the map's cells leave the
        # sphere), a cap's edge_mm rim; the 1st percentile, as a seen top's low end (its terminator's side stays high)
        if sphere is not None:
            fp, ox, oy = outline
            rim = fp & ~_eroded(fp)
            h_rim = sphere_height(sphere[0], ox[rim], oy[rim])
            h_rim = h_rim[np.isfinite(h_rim)]
            if len(h_rim):
                top_range = max_height - max(float(np.percentile(h_rim, 1)), edge_mm)
    if flank is not None:
        footprint += flank.area_mm2
        volume += flank.volume_mm3

    n_cells = int(mask.sum())
    centroid = [float(xx[mask].sum()), float(yy[mask].sum())]
    if flank is not None:
        n_cells += int(flank.added.sum())
        centroid = [centroid[0] + float(gxx[flank.added].sum()), centroid[1] + float(gyy[flank.added].sum())]
    return {
        "max_height_mm": max_height,
        "mean_height_mm": volume / footprint if footprint else 0.0,
        "top_range_mm": top_range,
        "slope_deg": slope,
        "volume_mm3": volume,
        "footprint_mm2": footprint,
        "centroid_mm": [centroid[0] / max(n_cells, 1), centroid[1] / max(n_cells, 1)],
        # how the top was measured (scan.json carries these beside the published fields)
        "top_model": model,
        "max_height_sd_mm": float(max_sd),
        "top_range_sd_mm": float(range_sd),
        "top_rms_mm": float(rms),
        "top_inliers": float(inliers),
        # what the footprint and volume hold of a flank no profile saw (0: none), and the area's sd
        "flank_area_mm2": 0.0 if flank is None else flank.area_mm2,
        "flank_volume_mm3": 0.0 if flank is None else flank.volume_mm3,
        "flank_area_sd_mm2": 0.0 if flank is None else flank.area_sd_mm2,
    }


# The most a frame's sweep can leave between a lit wall and the first profile on the top (a top facing the light
# at 35 deg is swept 2.4x faster than the belt: 1.5 mm a frame at 60 mm/s and 40 fps, 3.6 mm on it).
WALL_REACH_MM = 4.0
# How far past the region's box a curved top's flank may reach: a sphere's terminator under the 40 deg sheet lies
# at sin(50 deg) = 0.77 of its radius, its foot at most at the radius: 0.23 x 35 mm for the largest domes.
FLANK_REACH_MM = 8.0


def _grown(heightmap: HeightMap, region: Region, reach_mm: float) -> Region:
    """The region in a box grown by reach_mm each way (clipped to the map), its mask embedded."""
    px, py = heightmap.pitch
    dr, dc = int(math.ceil(reach_mm / py)), int(math.ceil(reach_mm / px))
    n_r, n_c = heightmap.z.shape
    r0, r1 = max(0, region.rows.start - dr), min(n_r, region.rows.stop + dr)
    c0, c1 = max(0, region.cols.start - dc), min(n_c, region.cols.stop + dc)
    mask = np.zeros((r1 - r0, c1 - c0), bool)
    a, b = region.rows.start - r0, region.cols.start - c0
    mask[a:a + region.mask.shape[0], b:b + region.mask.shape[1]] = region.mask
    return Region(slice(r0, r1), slice(c0, c1), mask)


APEX_DROP_MM = 1.0  # the apex fit takes the top's cells within this of its highest 3x3 mean


def fit_apex(xx: np.ndarray, yy: np.ndarray, z: np.ndarray, top: np.ndarray, highest: float):
    """(apex height, its sd) of a quadratic z = a + b x + c y + d x^2 + e x y + f y^2 fitted to the top's cells
    within APEX_DROP_MM of `highest`, or None where that is no cap (too few cells, not concave, or its apex
    outside the cells fitted). A sphere of radius >= 10 mm departs from the quadratic by < 0.01 mm there."""
    near = top & np.isfinite(z) & (z >= highest - APEX_DROP_MM)
    if near.sum() < 30:
        return None
    x, y, h = xx[near], yy[near], z[near]
    x0, y0 = float(x.mean()), float(y.mean())
    u, v = x - x0, y - y0
    design = np.column_stack([np.ones(len(u)), u, v, u * u, u * v, v * v])
    coef, *_ = np.linalg.lstsq(design, h, rcond=None)
    _, b, c, d, e, f = coef
    hessian = np.array([[2 * d, e], [e, 2 * f]])
    if not (hessian[0, 0] < 0 and np.linalg.det(hessian) > 0):
        return None
    du, dv = np.linalg.solve(hessian, [-b, -c])
    if not (u.min() <= du <= u.max() and v.min() <= dv <= v.max()):
        return None
    row = np.array([1.0, du, dv, du * du, du * dv, dv * dv])
    residual = h - design @ coef
    try:
        cov = np.linalg.inv(design.T @ design) * float(residual @ residual) / max(len(h) - 6, 1)
    except np.linalg.LinAlgError:
        return None
    return float(row @ coef), math.sqrt(max(float(row @ cov @ row), 0.0))


def curvature(x: np.ndarray, y: np.ndarray, z: np.ndarray, coef: np.ndarray) -> float:
    """RMS over the cells of a quadratic's departure from the plane coef (fit_plane's), both fitted to the
    cells within 3 x the plane's robust sigma (its inliers): the shape beyond a plane with the noise averaged
    out (a noise-free plane gives 0; a spherical cap of sagitta h over a disc about 0.29 h)."""
    ok = np.isfinite(z)
    u, v = x[ok] - x.mean(), y[ok] - y.mean()
    h = z[ok]
    # six unknowns: a few thousand cells spread over the top fix them as well as all of them (issue 16's cut)
    step = max(1, len(h) // CURVATURE_CELLS)
    u, v, h = u[::step], v[::step], h[::step]
    design = np.column_stack([np.ones(len(u)), u, v, u * u, u * v, v * v])
    residual = h - design[:, :3] @ coef
    sigma = 1.4826 * float(np.median(np.abs(residual))) if len(h) else 0.0
    keep = np.abs(residual) <= 3.0 * max(sigma, 0.02)
    if keep.sum() < 12:  # too few cells to tell a bend from noise: the residual itself bounds it
        return float(np.sqrt(np.mean(residual[keep] ** 2))) if keep.any() else 0.0
    a, b = design[keep], h[keep]
    normal, rhs = a.T @ a, a.T @ b  # normal equations: centred mm coordinates keep them well conditioned
    try:
        quad = np.linalg.solve(normal, rhs)
        flat = np.linalg.solve(normal[:3, :3], rhs[:3])
    except np.linalg.LinAlgError:  # the cells on one line: no surface to bend
        return 0.0
    return float(np.sqrt(np.mean((a @ quad - a[:, :3] @ flat) ** 2)))


def fit_plane(x: np.ndarray, y: np.ndarray, z: np.ndarray, *, rounds: int = 3):
    """Robust plane z = c0 + c1 (x - mean x) + c2 (y - mean y): least squares, outliers dropped, refitted.

    Returns (coef, inlier share, residual RMS of the inliers, covariance of coef). Outliers: residuals beyond
    3 robust sigmas (1.4826 MAD), at least 3 x 0.02 mm so a noise-free top keeps every cell. The least squares
    are the 3 x 3 normal equations: about the cells' mean, in mm, they are well conditioned (a top's extent is
    tens of mm), and they cost a third of an SVD's lstsq on the cut's path (issue 16), the same to 1e-12 mm.
    """
    u, v = x - x.mean(), y - y.mean()
    finite = np.isfinite(z)
    keep = finite
    coef = np.zeros(3)
    normal = None      # the last fit's normal matrix, and which cells it was made of
    fitted = None
    residual_all = None
    for _ in range(rounds + 1):
        if keep.sum() < 3:
            break
        uk, vk, zk = u[keep], v[keep], z[keep]
        su, sv = float(uk.sum()), float(vk.sum())
        suv = float(uk @ vk)
        normal = np.array([[len(zk), su, sv], [su, float(uk @ uk), suv], [sv, suv, float(vk @ vk)]])
        try:
            coef = np.linalg.solve(normal, np.array([float(zk.sum()), float(uk @ zk), float(vk @ zk)]))
        except np.linalg.LinAlgError:     # the cells on one line: no plane through them
            normal = None
            break
        fitted = keep
        residual_all = z - (coef[0] + coef[1] * u + coef[2] * v)
        sigma = 1.4826 * float(np.median(np.abs(residual_all[keep])))
        new = finite & (np.abs(residual_all) <= 3.0 * max(sigma, 0.02))
        if np.array_equal(new, keep):
            break
        keep = new
    residual = (z - (coef[0] + coef[1] * u + coef[2] * v) if residual_all is None else residual_all)[keep]
    n = int(keep.sum())
    rms = float(np.sqrt(np.mean(residual ** 2))) if n else float("inf")
    dof = max(n - 3, 1)
    if fitted is not keep and n:  # the cells changed after the last fit (or none was made)
        uk, vk = u[keep], v[keep]
        su, sv, suv = float(uk.sum()), float(vk.sum()), float(uk @ vk)
        normal = np.array([[n, su, sv], [su, float(uk @ uk), suv], [sv, suv, float(vk @ vk)]])
    try:
        if normal is None:
            raise np.linalg.LinAlgError("no fit")
        cov = np.linalg.inv(normal) * float(residual @ residual) / dof
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    return coef, n / max(len(z), 1), rms, cov


def _cell_noise(z: np.ndarray, top: np.ndarray) -> float:
    """Height noise of a top from neighbouring cells' differences (robust: 1.4826 MAD / sqrt 2)."""
    both = top[:, 1:] & top[:, :-1]
    d = (z[:, 1:] - z[:, :-1])[both]
    if len(d) < 4:
        return 0.0
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))

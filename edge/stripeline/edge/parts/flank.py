"""A curved top's unseen flank: the cells beside a footprint no profile saw, and the fitted sphere carried over them.

A cap's or dome's far flank grows steeper than the light sheet (laser shadow) or the camera's line of sight
(occlusion) can reach: past that terminator nothing is seen, and the map holds NaN there, or the belt level
the scan builder fills a step's shadow with. The footprint would stop at the terminator, not at the foot.

Which cells were not seen is read off the profiles themselves, per map column: a cell lies in a shadow if the
samples bracketing it in y are one on the part and one on the belt, further apart than the column's frames
explain (SHADOW_SPACINGS of its typical sample spacing: a step seen between two frames, or a frame or two
dropped, is no shadow), and it is not within half a cell of the belt sample; a NaN cell was not seen at all.
Over those cells, connected to the footprint, the top's sphere (fitted to the whole seen top, robustly) is
carried down to the rim height; a cell a profile saw as belt is never added. The result says how much it
added and how sure that is (the rim's position from the fit's residual over the slope there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

# A gap between a part sample and a belt sample longer than this many of the column's typical sample
# spacings is a shadow (the stripe jumped over ground it could not reach); shorter is a step seen between two
# frames, or up to ScanParams.max_missing_frames (2) dropped frames.
SHADOW_SPACINGS = 4.0
# The top is carried over unseen cells only where a sphere explains it to about the map's noise.
SPHERE_RMS_MM = 0.15
SPHERE_INLIERS = 0.85
MIN_TOP_CELLS = 60
SPHERE_CELLS = 3000  # at most about this many of the top's cells go into the sphere's fit
# ... and only inside the outline the seen rim draws: a circle about the sphere's axis through the footprint's
# edge cells that border seen belt, explaining them to within this many cells (robust spread: a rim's lattice
# and its one-cell halo spread 1-1.5 cells; an outline that is no circle, millimetres). Beyond a terminator a
# sphere may still stand under the light (a dome's wall top already steeper than the sheet): only the rest of
# the outline says where the wall is. A top whose seen rim is no circle gets no flank.
OUTLINE_RMS_CELLS = 2.0
MIN_OUTLINE_CELLS = 40


@dataclass
class Flank:
    """Cells added to a footprint (bool, the region's box), their heights, and what that adds with its sd."""

    added: np.ndarray
    heights: np.ndarray  # on the box; meaningful where `added`
    area_mm2: float
    volume_mm3: float
    area_sd_mm2: float
    sphere: tuple[float, float, float, float]  # (cx, cy, cz, radius) mm
    rms_mm: float
    outline: tuple[float, float, float]  # (cx, cy, radius) mm of the seen rim's circle (about the sphere's axis)


def fit_sphere(x: np.ndarray, y: np.ndarray, z: np.ndarray, *, rounds: int = 3):
    """Robust sphere through map points: ((cx, cy, cz, radius), inlier share, height residual RMS) or None.

    Algebraic least squares (x^2 + y^2 + z^2 = 2 a x + 2 b y + 2 c z + d), points further than 3 robust sigmas
    (at least 3 x 0.02 mm) from the sphere dropped, refitted; the RMS is of the heights (z minus the sphere's
    upper sheet), the quantity the map measures.
    """
    x0, y0, z0 = float(x.mean()), float(y.mean()), float(z.mean())
    u, v, w = x - x0, y - y0, z - z0
    design = np.column_stack([2 * u, 2 * v, 2 * w, np.ones(len(u))])
    rhs = u * u + v * v + w * w
    keep = np.ones(len(u), bool)
    sphere = None
    for _ in range(rounds + 1):
        if keep.sum() < 10:
            return None
        sol, *_ = np.linalg.lstsq(design[keep], rhs[keep], rcond=None)
        a, b, c, d = sol
        r2 = d + a * a + b * b + c * c
        if not (np.isfinite(r2) and r2 > 0):
            return None
        sphere = (a + x0, b + y0, c + z0, math.sqrt(r2))
        residual = z - sphere_height(sphere, x, y)
        ok = np.isfinite(residual)
        sigma = 1.4826 * float(np.median(np.abs(residual[keep & ok]))) if (keep & ok).any() else np.inf
        new = ok & (np.abs(residual) <= 3.0 * max(sigma, 0.02))
        if np.array_equal(new, keep):
            break
        keep = new
    residual = (z - sphere_height(sphere, x, y))[keep]
    if not len(residual) or not np.isfinite(residual).all():
        return None
    return sphere, float(keep.mean()), float(np.sqrt(np.mean(residual ** 2)))


def sphere_height(sphere, x, y) -> np.ndarray:
    """The sphere's upper sheet at map (x, y); NaN outside its equator."""
    cx, cy, cz, r = sphere
    q = r * r - (x - cx) ** 2 - (y - cy) ** 2
    with np.errstate(invalid="ignore"):
        return np.where(q >= 0, cz + np.sqrt(np.where(q >= 0, q, 0.0)), np.nan)


def unseen(z: np.ndarray, ys: np.ndarray, cols: slice, profiles, *, edge_mm: float, pitch_y: float,
           sheet_s: float | None = None, where: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hidden, shadow, ceiling) on a box (z: its heights, ys: its rows' y, cols: its map columns): the cells no profile
    saw (module docstring), those of them in a shadow gap (seen part on one side, seen belt on the other), and
    the highest a surface there can stand: below the light sheet of the frames
    whose samples bracket the cell (their light passed through there to reach the sample), +inf unknown.

    sheet_s: the sheet's dy/dz in the map (ScanBuilder.sheet_s: the sheet at a fixed x is y = Y + s z);
    where: the cells to look at (default all; the others come back as the map has them: hidden where NaN)."""
    shadow, ceiling = shadows(column_samples(ys, cols, profiles), ys, z.shape, edge_mm=edge_mm, pitch_y=pitch_y,
                              sheet_s=sheet_s, where=where)
    return ~np.isfinite(z) | shadow, shadow, ceiling


def column_samples(ys: np.ndarray, cols: slice, profiles):
    """The profiles' samples over map columns `cols` near a box whose rows lie at ys, each column's in y order and
    laid end to end as one sorted key (column * span + y), with each column's typical sample spacing: what
    shadows() asks, made once for a box; None without samples there."""
    if profiles is None:
        return None
    _, rows_y, rows_z = profiles
    if not len(rows_y):
        return None
    c0, c1 = cols.start, cols.stop
    Y = np.stack([r[c0:c1] for r in rows_y]).astype(np.float64, copy=False)
    Z = np.stack([r[c0:c1] for r in rows_z]).astype(np.float64, copy=False)
    n_cols = c1 - c0
    ok = np.isfinite(Y) & np.isfinite(Z)
    lo, hi = float(ys[0]), float(ys[-1])
    # a shadow's far sample may lie well beyond the box (a 60 mm part's shadow is 50 mm long), further ones do
    # not matter
    reach = 100.0
    with np.errstate(invalid="ignore"):
        ok &= (Y >= lo - reach) & (Y <= hi + reach)
    if not ok.any():
        return None
    span = (hi - lo) + 2.0 * reach + 1.0
    # sorted column by column (each column's frames come nearly in y order: a short stable sort per column, not
    # one over all samples), then laid end to end
    y_t = np.where(ok, Y, np.inf).T
    order = np.argsort(y_t, axis=1, kind="stable")
    y_t = np.take_along_axis(y_t, order, axis=1)
    z_t = np.take_along_axis(Z.T, order, axis=1)
    kept = np.isfinite(y_t)
    col = np.broadcast_to(np.arange(n_cols, dtype=np.float64)[:, None], y_t.shape)[kept]
    y_s = y_t[kept] - lo
    key = col * span + (y_s + reach)
    # each column's typical spacing between neighbouring samples (its median gap)
    with np.errstate(invalid="ignore"):
        gaps = np.sort(np.diff(np.where(kept, y_t, np.nan), axis=1), axis=1)  # NaN last
    count = np.isfinite(gaps).sum(axis=1)
    spacing = np.full(n_cols, np.inf)
    has = count > 0
    if has.any():
        spacing[has] = np.take_along_axis(gaps, ((count - 1) // 2)[:, None], axis=1)[:, 0][has]
    return key, z_t[kept], y_s, col, spacing, (lo, span, reach)


def shadows(samples, ys: np.ndarray, shape: tuple, *, edge_mm: float, pitch_y: float, sheet_s: float | None = None,
            where: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(shadow, ceiling) of unseen() over a box of `shape` (rows at ys) from its column_samples(), at the cells
    `where` (default all; elsewhere no shadow, ceiling +inf): each cell needs only its own column's samples."""
    ceiling = np.full(shape, np.inf)
    shadow = np.zeros(shape, bool)
    if samples is None:
        return shadow, ceiling
    key, zs, y_s, col, spacing, (lo, span, reach) = samples
    # the two samples bracketing each cell in its column
    q_r, q_c = np.nonzero(np.ones(shape, bool) if where is None else where)
    qc = q_c.astype(np.float64)
    qy = ys[q_r] - lo
    b = np.searchsorted(key, qc * span + qy + reach)
    a = b - 1
    a_c, b_c = np.clip(a, 0, len(key) - 1), np.clip(b, 0, len(key) - 1)
    qcol = qc.astype(np.intp)
    has_a = (a >= 0) & (col[a_c] == qcol)
    has_b = (b < len(key)) & (col[b_c] == qcol)
    za, zb = zs[a_c], zs[b_c]
    ya, yb = y_s[a_c], y_s[b_c]
    one_on_part = (za > edge_mm) != (zb > edge_mm)
    long_gap = (yb - ya) > SHADOW_SPACINGS * spacing[qcol]
    # not within half a cell of the belt-side sample (that one saw belt there)
    belt_y = np.where(za > edge_mm, yb, ya)
    off_belt = np.abs(qy - belt_y) > 0.5 * pitch_y
    shadow[q_r, q_c] = has_a & has_b & one_on_part & long_gap & off_belt
    if sheet_s is not None and sheet_s != 0.0:
        # a sample's light came down its sheet, y = y_k + s (z - z_k) for z above z_k: air all the way
        with np.errstate(invalid="ignore", divide="ignore"):
            for has, yk, zk in ((has_a, ya, za), (has_b, yb, zb)):
                ray = zk + (qy - yk) / sheet_s
                bound = np.where(has & (ray >= zk), ray, np.inf)
                ceiling[q_r, q_c] = np.minimum(ceiling[q_r, q_c], bound)
    return shadow, ceiling


def top_sphere(z: np.ndarray, top: np.ndarray, xx: np.ndarray, yy: np.ndarray):
    """(sphere, inlier share, RMS) fitted to a top's cells where a sphere explains it (SPHERE_RMS_MM, SPHERE_INLIERS),
    else None."""
    if top.sum() < MIN_TOP_CELLS:
        return None
    # a sphere has 4 unknowns: a few thousand cells spread over the top fix it as well as all of them
    step = max(1, int(top.sum()) // SPHERE_CELLS)
    fit = fit_sphere(xx[top][::step], yy[top][::step], z[top][::step])
    if fit is None:
        return None
    _, inliers, rms = fit
    if rms > SPHERE_RMS_MM or inliers < SPHERE_INLIERS:
        return None
    return fit


def extend_flank(z: np.ndarray, mask: np.ndarray, top: np.ndarray, xx: np.ndarray, yy: np.ndarray, cols: slice,
                 profiles, *, sheet_s: float, edge_mm: float, cell_mm2: float, pitch_mm: float,
                 fit=False) -> Flank | None:
    """The sphere of the seen top carried over the cells next to the footprint no profile saw (unseen: the box is
    xx, yy over the map's columns `cols`), where it stays under the light that passed there (a sphere above it
    is no surface there; the top ended before, in a step such as a dome's wall) and inside the circle the seen
    rim draws; None where no sphere fits the top or nothing is added. fit: top_sphere() of the same top where the
    caller has it already (None: no sphere fits), else it is fitted here."""
    if fit is False:
        fit = top_sphere(z, top, xx, yy)
    if fit is None:
        return None
    sphere, inliers, rms = fit
    h = sphere_height(sphere, xx, yy)
    # everything below happens where the sphere stands above the rim or the footprint lies, and two cells around
    # (a 3x3 neighbour and the gradient's central difference see the same cells as on the whole box)
    with np.errstate(invalid="ignore"):
        there = mask | (h > edge_mm)
    rows, cs = np.flatnonzero(there.any(axis=1)), np.flatnonzero(there.any(axis=0))
    if not len(rows):
        return None
    r0, r1 = max(0, int(rows[0]) - 2), min(mask.shape[0], int(rows[-1]) + 3)
    c0, c1 = max(0, int(cs[0]) - 2), min(mask.shape[1], int(cs[-1]) + 3)
    win = np.s_[r0:r1, c0:c1]
    m, hw, xw, yw = mask[win], h[win], xx[win], yy[win]
    # which cells were seen matters beside the footprint (its seen rim draws the outline) and, inside that
    # outline, where the sphere could add one: asked in that order, each cell of its own column's samples
    samples = column_samples(yy[:, 0], slice(cols.start + c0, cols.start + c1), profiles)
    rows_y, pitch_y = yy[:, 0], float(yy[1, 0] - yy[0, 0])  # shadows() works on whole columns (the box's y span)
    whole = (mask.shape[0], c1 - c0)
    ring = ~m & dilate3(m)
    look = np.zeros(whole, bool)
    look[r0:r1] = ring
    shadow, ceiling = shadows(samples, rows_y, whole, edge_mm=edge_mm, pitch_y=pitch_y, sheet_s=sheet_s, where=look)
    shadow, ceiling = shadow[r0:r1], ceiling[r0:r1]
    nan = ~np.isfinite(z[win])
    circle = rim_circle(m, nan | shadow, xw, yw, sphere[:2], pitch_mm=pitch_mm)
    if circle is None:
        return None
    ox, oy, o_r = circle
    # edge cells' centres lie 0 to 1 cell inside the rim: half a cell on average
    inside = np.hypot(xw - ox, yw - oy) <= o_r + 0.5 * pitch_mm
    look[:] = False
    with np.errstate(invalid="ignore"):
        look[r0:r1] = ~m & ~ring & inside & (hw > edge_mm)
    if look.any():
        more, high = shadows(samples, rows_y, whole, edge_mm=edge_mm, pitch_y=pitch_y, sheet_s=sheet_s, where=look)
        shadow |= more[r0:r1]
        ceiling = np.minimum(ceiling, high[r0:r1])
    hidden = nan | shadow
    if not (hidden & ~m).any():
        return None
    out = carry(hw, m, hidden & inside, ceiling, rms=rms, edge_mm=edge_mm, cell_mm2=cell_mm2, pitch_mm=pitch_mm)
    if out is None:
        return None
    added_w, area, volume, area_sd = out
    added = np.zeros(mask.shape, bool)
    added[win] = added_w
    return Flank(added, h, area, volume, area_sd, tuple(float(v) for v in sphere), rms,
                 (float(ox), float(oy), float(o_r)))


def rim_circle(mask: np.ndarray, hidden: np.ndarray, xx: np.ndarray, yy: np.ndarray, centre, *, pitch_mm: float):
    """(cx, cy, radius) of the circle about `centre` (the sphere's axis: a cap or dome is a solid of revolution)
    that the seen rim draws (footprint cells next to cells seen as belt, not next to hidden ones): the median
    distance of those cells, or None where that rim is too short or no such circle (robust spread of the
    distances above OUTLINE_RMS_CELLS). A free circle fit would follow the rim's one-cell halo on the lit side."""
    edge = mask & dilate3(~mask)  # beyond the box counts as footprint, as a 3x3 erosion with border 1
    belt = ~mask & ~hidden
    real = edge & dilate3(belt) & ~dilate3(hidden & ~mask)
    if real.sum() < MIN_OUTLINE_CELLS:
        return None
    cx, cy = float(centre[0]), float(centre[1])
    d = np.hypot(xx[real] - cx, yy[real] - cy)
    radius = float(np.median(d))
    spread = 1.4826 * float(np.median(np.abs(d - radius)))
    if spread > OUTLINE_RMS_CELLS * pitch_mm:
        return None
    return cx, cy, radius


def carry(h: np.ndarray, mask: np.ndarray, hidden: np.ndarray, ceiling: np.ndarray, *, rms: float, edge_mm: float,
          cell_mm2: float, pitch_mm: float):
    """(added cells, area, volume, area sd) of a fitted surface h carried over hidden cells connected to the
    footprint where it stands above the rim and under the light (ceiling), or None where none qualify."""
    with np.errstate(invalid="ignore"):
        # the sheet's light passed a cell's centre; the surface may reach up to it within the fit's noise
        candidate = hidden & ~mask & (h > edge_mm) & (h <= ceiling + max(3.0 * rms, 0.05))
    if not candidate.any():
        return None
    labels, _ = ndimage.label(candidate | mask)
    touching = np.unique(labels[mask])
    added = candidate & np.isin(labels, touching[touching > 0])
    if not added.any():
        return None
    area = float(added.sum() * cell_mm2)
    volume = float(np.clip(h[added], 0.0, None).sum() * cell_mm2)
    # the new rim's position: the fit's height error over the slope there, along the added rim's length
    outer = added & dilate3(~(added | mask), border=True)
    slope = np.hypot(*gradient_at(np.where(np.isfinite(h), h, 0.0), outer, pitch_mm))
    radial = rms / np.maximum(slope, 0.2) if slope.size else np.zeros(0)
    return added, area, volume, float(np.sum(radial) * pitch_mm)


def dilate3(a: np.ndarray, *, border: bool = False) -> np.ndarray:
    """a's 3x3 binary dilation (ndimage.binary_dilation with a 3x3 square, cells beyond the array `border`), as two
    shifted passes: a tenth of ndimage's cost on these boxes."""
    if border:
        return dilate3(np.pad(a, 1, constant_values=True))[1:-1, 1:-1]
    out = a.copy()
    out[1:] |= a[:-1]
    out[:-1] |= a[1:]
    rows = out.copy()
    out[:, 1:] |= rows[:, :-1]
    out[:, :-1] |= rows[:, 1:]
    return out


def gradient_at(f: np.ndarray, where: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """np.gradient(f, spacing) (d/drow, d/dcolumn) at the cells `where` only: central differences inside, one-sided
    at the array's edges, the same arithmetic."""
    r, c = np.nonzero(where)
    out = []
    for i, n, idx in ((0, f.shape[0], r), (1, f.shape[1], c)):
        lo, hi = np.maximum(idx - 1, 0), np.minimum(idx + 1, n - 1)
        a = (r, lo) if i else (lo, c)
        b = (r, hi) if i else (hi, c)
        inner = (idx > 0) & (idx < n - 1)
        out.append(np.where(inner, (f[b] - f[a]) / (2.0 * spacing), (f[b] - f[a]) / spacing))
    return out[0], out[1]

"""Height-map cells at the edge of a camera shadow: their stripe was cut by the part that hides the surface beyond.

A part hides from the camera the lower surface behind it (the belt beside its far side, or beyond a box's corner).
Where the sheet's thickness straddles that shadow's edge, the camera sees only the part of the stripe on the near
side: its centre moves towards the sheet's edge, and triangulated on the sheet's centre plane it stands up to the
sheet's half thickness of sweep above the surface (issue 10, envelope seeds 2, 23, 24: 1.0-1.3 mm; the oracle's own
rays show one to three of its seven sub-sheets seen). The lit surface is there, but its height from such a stripe
is not: the cell is left unseen (NaN), as the shadow beside it.

Which cells: at one map x the sheet lights the surface over its thickness along y. A stripe's centre moves if the
camera misses any of the light the peak fit reads, the fit's window of rows (+- half_window), whose reach on the
belt is `window_band_mm`. So a cell within that band (along y, on its surface) of a point the camera could not see
(the map itself stands above that point's line of sight to the camera, by more than `margin_mm`) may carry a cut
stripe, and is dropped.
"""

from __future__ import annotations

import numpy as np


def hidden_from_camera(z: np.ndarray, xs: np.ndarray, ys: np.ndarray, view, *, margin_mm: float,
                       occluders: np.ndarray | None = None) -> np.ndarray:
    """(rows, cols) bool: finite cells whose line of sight to the camera passes under the map's surface
    (`occluders`, default z itself: the cells of z are then only where the rays start).

    z: heights (rows along y, columns along x; NaN unseen); view(x, y, z) -> (vx, vy, vz) the direction from
    points to the camera when they were lit (vz > 0). A cell's ray is followed a cell at a time from one cell's
    distance on (its own slope is no occluder), and it is hidden where the map stands more than margin_mm above
    the ray. The ray is followed only as far as something round the cell could still stand above it: the
    highest cell within r cells, for r = 1, 2, 4, ... (cells far from anything taller are not followed at all)."""
    z = np.asarray(z, dtype=np.float64)
    xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    n_y, n_x = z.shape
    out = np.zeros(z.shape, dtype=bool)
    finite = np.isfinite(z)
    if not finite.any() or n_x < 2 or n_y < 2:
        return out
    px, py = float(xs[1] - xs[0]), float(ys[1] - ys[0])
    step = min(abs(px), abs(py))
    occ = z if occluders is None else np.asarray(occluders, dtype=np.float64)
    filled = np.where(np.isfinite(occ), occ, -np.inf)
    top = float(filled.max())
    # a bound below every ray's rise, to leave out, before any ray is looked at, the cells nothing round could
    # stand above
    lo_z = float(np.nanmin(z))
    rise_lo = least_rise(view, xs[[0, -1]], ys[[0, -1]], lo_z, max(top, lo_z))
    if not rise_lo > 0:
        return out
    # Rings of cells at distances (r/2, r] cells, r = 1, 2, 4, ...: the highest cell of each ring's square (one cell
    # wider: a ray's point is taken at its nearest cell). A ray must be followed to the last ring whose square's
    # highest cell it has not yet passed where the ring begins.
    r_max = max(1, int(np.ceil((top - margin_mm - lo_z) / (rise_lo * step))))
    squares, starts = [], []
    near = _grow(filled, 1)
    r, r_prev = 1, 0
    maybe = np.zeros(z.shape, dtype=bool)
    while r_prev < r_max:
        near = _grow(near, r - r_prev)
        squares.append(near)
        starts.append(r_prev)
        with np.errstate(invalid="ignore"):
            maybe |= near - margin_mm > z + rise_lo * (r_prev * step)
        r_prev, r = r, 2 * r
    rows, cols = np.nonzero(maybe & finite)
    if not len(rows):
        return out
    x, y, h = xs[cols], ys[rows], z[rows, cols]
    vx, vy, vz = (np.broadcast_to(np.asarray(v, dtype=np.float64), h.shape) for v in view(x, y, h))
    horiz = np.hypot(vx, vy)
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where((vz > 0) & (horiz > 0), vz / horiz, np.inf)  # height the ray gains per mm of run
    reach = np.zeros(len(h))
    for near, r_prev in zip(squares, starts):
        open_ring = near[rows, cols] - margin_mm > h + rise * (r_prev * step)
        reach = np.where(open_ring, max(2 * r_prev, 1) * step, reach)
    n_steps = np.floor(reach / step + 1.0).astype(np.int64)
    ux, uy = vx / np.where(horiz > 0, horiz, 1.0), vy / np.where(horiz > 0, horiz, 1.0)
    live = np.flatnonzero(n_steps >= 1)
    hidden = np.zeros(len(h), dtype=bool)
    k = 1
    while len(live):
        d = k * step
        xr, yr, zr = x[live] + ux[live] * d, y[live] + uy[live] * d, h[live] + rise[live] * d
        i = np.rint((yr - ys[0]) / py).astype(np.int64)
        j = np.rint((xr - xs[0]) / px).astype(np.int64)
        inside = (i >= 0) & (i < n_y) & (j >= 0) & (j < n_x)
        above = inside & (filled[np.where(inside, i, 0), np.where(inside, j, 0)] > zr + margin_mm)
        hidden[live[above]] = True
        live = live[~above & inside & (n_steps[live] > k)]
        k += 1
    out[rows[hidden], cols[hidden]] = True
    return out


def least_rise(view, x_ends, y_ends, z_lo: float, z_top: float) -> float:
    """A bound below the rise (height gained per mm of run towards the camera) of every line of sight from the
    box x_ends x y_ends x [z_lo, z_top]: the least height to the camera over the farthest run to it, both at the
    box's corners (the run is convex in x and z); 0 or less when some ray does not rise."""
    cx, cy = np.meshgrid(np.asarray(x_ends, dtype=np.float64), np.asarray(y_ends, dtype=np.float64))
    cz = np.concatenate([np.full(4, float(z_lo)), np.full(4, float(z_top))])
    bx, by, bz = (np.asarray(v, dtype=np.float64) for v in view(np.tile(cx.ravel(), 2), np.tile(cy.ravel(), 2), cz))
    return float(np.min(bz) / max(float(np.max(np.hypot(bx, by))), 1e-12))


def reach_columns(view, x_ends, y_ends, z_lo: float, z_top: float, *, margin_mm: float, pitch: float) -> int | None:
    """How many map columns (of `pitch` mm) aside an occluder at most z_top can hide a cell of the box x_ends x
    y_ends at z_lo or higher from the camera (as hidden_from_camera decides: more than margin_mm above the line
    of sight, a ray's point taken at its nearest cell); None when some line of sight does not rise (no bound)."""
    rise = least_rise(view, x_ends, y_ends, z_lo, max(z_top, z_lo))
    if not rise > 0:
        return None
    return max(0, int(np.ceil((float(z_top) - float(z_lo) - float(margin_mm)) / (rise * pitch)))) + 1


def _grow(square_max: np.ndarray, d: int) -> np.ndarray:
    """The maxima over squares d cells wider each way than those `square_max` holds (of half-width h; d <= h + 1,
    so the shifted copies cover the edges too; of single cells, d = 1), nothing beyond the edges: what
    ndimage.maximum_filter(size=2d+1, mode="constant", cval=-inf) gives, from three shifted copies an axis (a fifth
    of its time)."""
    a = square_max
    rows = a.copy()
    np.maximum(rows[d:], a[:-d], out=rows[d:])
    np.maximum(rows[:-d], a[d:], out=rows[:-d])
    out = rows.copy()
    np.maximum(out[:, d:], rows[:, :-d], out=out[:, d:])
    np.maximum(out[:, :-d], rows[:, d:], out=out[:, :-d])
    return out


def shadow_edge(z: np.ndarray, xs: np.ndarray, ys: np.ndarray, view, *, band_mm: float, sheet_s: float,
                margin_mm: float) -> np.ndarray:
    """(rows, cols) bool: seen cells within band_mm along y of a point hidden from the camera (hidden_from_camera),
    those included, on its surface: the cells whose stripe the camera may have seen cut (module docstring).

    On its surface: a cut stripe's light lies within the band on the hidden point's surface; triangulated on the
    centre plane (y = Y + sheet_s z) it reads at most band_mm / |sheet_s| above it. The band runs along the column
    through cells within that (and margin_mm) of the hidden point's height, so it stops at a step up to the part
    beside (its top is lit by the sheet elsewhere in the image). An unseen (NaN) cell within the band of a seen one
    is taken as the lower of its column's nearest seen cells either side continued (as the map fills a shadow), so a
    hidden strip the map left unseen still marks its edge."""
    z = np.asarray(z, dtype=np.float64)
    finite = np.isfinite(z)
    out = np.zeros(z.shape, dtype=bool)
    seen_rows, seen_cols = np.flatnonzero(finite.any(axis=1)), np.flatnonzero(finite.any(axis=0))
    if len(seen_rows) < 2 or len(seen_cols) < 2:
        return out
    # the box of seen cells only (a part's cut is a few columns of a belt-wide map)
    r0, r1, c0, c1 = seen_rows[0], seen_rows[-1] + 1, seen_cols[0], seen_cols[-1] + 1
    if (r1 - r0, c1 - c0) != z.shape:
        out[r0:r1, c0:c1] = shadow_edge(z[r0:r1, c0:c1], np.asarray(xs)[c0:c1], np.asarray(ys)[r0:r1], view,
                                        band_mm=band_mm, sheet_s=sheet_s, margin_mm=margin_mm)
        return out
    py = abs(float(ys[1] - ys[0]))
    reach = int(np.floor(band_mm / py + 1e-9))
    # unseen cells within the band of a seen cell of their column: the lower side's height
    n_r = z.shape[0]
    idx = np.arange(n_r, dtype=np.int32)[:, None]
    last = np.maximum.accumulate(np.where(finite, idx, -1), axis=0)  # the nearest seen row at or before
    nxt = np.minimum.accumulate(np.where(finite, idx, n_r)[::-1], axis=0)[::-1]  # and at or after
    ext = z.copy()
    r_u, c_u = np.nonzero(~finite)
    before_row, after_row = last[r_u, c_u], nxt[r_u, c_u]
    before = np.where(before_row >= 0, z[np.maximum(before_row, 0), c_u], np.nan)
    after = np.where(after_row < n_r, z[np.minimum(after_row, n_r - 1), c_u], np.nan)
    near_seen = (((r_u - before_row) <= reach) & (before_row >= 0)) | (((after_row - r_u) <= reach) & (after_row < n_r))
    ext[r_u, c_u] = np.where(near_seen, np.fmin(before, after), np.nan)
    hidden = hidden_from_camera(ext, xs, ys, view, margin_mm=margin_mm, occluders=z)
    if not hidden.any():
        return hidden & finite
    lift = band_mm / max(abs(float(sheet_s)), 1e-9) + margin_mm
    out = hidden.copy()
    some = np.flatnonzero(hidden.any(axis=0))  # the band runs along columns: only those with a hidden point
    hidden, ext = hidden[:, some], ext[:, some]
    near = hidden.copy()
    src = np.where(hidden, ext, np.nan)  # the hidden point's height, carried along the band
    down, up = src.copy(), src.copy()
    with np.errstate(invalid="ignore"):
        for _ in range(reach):
            d = np.full_like(down, np.nan)
            d[:-1] = down[1:]  # from row i + 1 to row i
            down = np.where(np.abs(ext - d) <= lift, d, np.nan)
            u = np.full_like(up, np.nan)
            u[1:] = up[:-1]  # from row i to row i + 1
            up = np.where(np.abs(ext - u) <= lift, u, np.nan)
            near |= np.isfinite(down) | np.isfinite(up)
    out[:, some] = near
    return out & finite


def window_band_mm(triangulator, half_window: int) -> float:
    """The belt's extent along y (mm) that the peak fit's window (+- half_window rows) reads round a stripe on
    the belt: an occluder hiding any of it can move the stripe's centre. Rows' rays meet the belt plane at the
    row where the sheet meets the belt, per image column; the median over the columns."""
    from ..calibration import intersect_plane

    cal = triangulator.calibration
    lut_z = triangulator.lut[..., 2]
    n_rows, n_cols = lut_z.shape
    with np.errstate(invalid="ignore"):
        row = np.nanargmin(np.where(np.isfinite(lut_z), np.abs(lut_z), np.inf), axis=0)
    cols = np.arange(n_cols, dtype=np.float64)
    r0 = np.clip(row, 0, n_rows - 2).astype(np.float64)
    if triangulator.along == "columns":
        a, b = np.column_stack([cols, r0]), np.column_stack([cols, r0 + 1.0])
    else:  # the stripe runs down the image: positions are columns
        a, b = np.column_stack([r0, cols]), np.column_stack([r0 + 1.0, cols])
    pa = triangulator.belt_map.belt_frame(intersect_plane(cal.rays(a), cal.belt_plane))
    pb = triangulator.belt_map.belt_frame(intersect_plane(cal.rays(b), cal.belt_plane))
    per_row = np.linalg.norm(pb - pa, axis=1)
    return float(half_window) * float(np.nanmedian(per_row))

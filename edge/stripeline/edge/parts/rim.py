"""A planar top's rim on its lit wall: where the profiles saw the wall below the top, per map column.

A wall facing the light is swept from its foot to the top's rim by successive frames, each seeing it at one
height in each column: a run of samples at (nearly) one y, below the top. The top's rim stands right above
that wall, so the fitted plane evaluated at the wall's y is the rim's height there. The height map cannot say
as much: a fast sweep of a top facing the light leaves up to a whole frame's sweep (about a millimetre along
the belt) between the wall and the first profile on the top, and the map's outline stops at that profile.

Per column and side of the footprint (near or far wall), the wall's y is the median of its samples (at least
MIN_WALL_SAMPLES, their quartiles within a cell: a side wall along the belt spreads its samples in y); along the
outline, a running median over SMOOTH_COLUMNS neighbouring columns drops the odd
column whose wall is a corner's or a reflection's. On the envelope oracle the lit wall's y lands within
0.03 mm (5th-95th percentile, after the map frame's half-count offset) of the true wall.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

MIN_WALL_SAMPLES = 3  # a column's wall is the median of at least this many samples below the top
SMOOTH_COLUMNS = 5  # running median of the wall's y along the outline


def wall_points(plane, cols: slice, xs: np.ndarray, ys: np.ndarray, mask: np.ndarray, profiles, *, edge_mm: float,
                below_mm: float, within: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of the lit wall under the rim, in the box's columns that saw one (empty arrays: none).

    plane(x, y): the fitted top's height; xs, ys: the box's column x and row y; mask: its footprint. A wall
    sample stands above edge_mm and at least below_mm under the plane, in a footprint cell or next to one.
    within: only the box's columns [a, b) are looked at (where a rim could matter).
    """
    empty = np.zeros(0), np.zeros(0)
    if profiles is None or not len(profiles[1]) or len(ys) < 2:
        return empty
    if within is not None:
        a, b = max(0, int(within[0])), min(len(xs), int(within[1]))
        if b <= a:
            return empty
        cols, xs, mask = slice(cols.start + a, cols.start + b), xs[a:b], mask[:, a:b]
    _, rows_y, rows_z = profiles
    c0, c1 = cols.start, cols.stop
    Y = np.stack([r[c0:c1] for r in rows_y]).astype(np.float64, copy=False)
    Z = np.stack([r[c0:c1] for r in rows_z]).astype(np.float64, copy=False)
    pitch_y = float(ys[1] - ys[0])
    with np.errstate(invalid="ignore"):
        row = np.rint((Y - ys[0]) / pitch_y)
        inside = np.isfinite(row) & (row >= 0) & (row < len(ys)) & np.isfinite(Z)
    if not inside.any():
        return empty
    near = mask.copy()
    near[1:] |= mask[:-1]
    near[:-1] |= mask[1:]
    p, c = np.nonzero(inside)
    r = row[p, c].astype(np.intp)
    y, z = Y[p, c], Z[p, c]
    wall = near[r, c] & (z > edge_mm) & (z < plane(xs[c], y) - below_mm)
    if not wall.any():
        return empty
    c, y = c[wall], y[wall]
    # a column meets the outline twice: its near and far walls are told apart by the footprint's middle
    middle = (mask * ys[:, None]).sum(axis=0) / np.maximum(mask.sum(axis=0), 1)
    side = (y > middle[c]).astype(np.intp)
    group = 2 * c + side
    order = np.lexsort((y, group))
    group, y = group[order], y[order]
    groups, start, count = np.unique(group, return_index=True, return_counts=True)
    # a wall facing the light gives its samples at one y (frame after frame, higher and higher); a wall along
    # the belt (a side) gives them spread along y: only a tight run (quartiles within a cell) is a lit wall
    q1, q3 = y[start + count // 4], y[start + (3 * count) // 4]
    ok = (count >= MIN_WALL_SAMPLES) & (q3 - q1 <= pitch_y)
    groups, wall_y = groups[ok], y[start[ok] + (count[ok] - 1) // 2]
    out_x, out_y = [], []
    for s in (0, 1):
        g = groups % 2 == s
        col, wy = groups[g] // 2, wall_y[g]
        # running median along each stretch of consecutive columns (a median across a gap would mix two
        # stretches of wall); a column further than 2 cells from it is a corner's or a stray's
        for run in np.split(np.arange(len(col)), np.flatnonzero(np.diff(col) > 1) + 1):
            if len(run) < SMOOTH_COLUMNS:
                continue
            smooth = ndimage.median_filter(wy[run], size=SMOOTH_COLUMNS, mode="nearest")
            keep = np.abs(wy[run] - smooth) <= 2.0 * pitch_y
            out_x.append(xs[col[run][keep]])
            out_y.append(smooth[keep])
    if not out_x:
        return empty
    return np.concatenate(out_x), np.concatenate(out_y)

"""A planar top's rim: on its lit wall, where the profiles saw the wall below the top, per map column; at corners.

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

corner(): the rim at a corner of the outline, where its straight edges either side of the extreme cell meet (the
outermost cell of a lattice lies up to a cell diagonal inside a corner).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

# a column's wall is the median of at least this many samples below the top: the camera sees a lit wall nearly
# edge-on (3 deg off its plane on bench seed 1086's wedge: 2 samples a column), strays are the running median's
MIN_WALL_SAMPLES = 2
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
    # one row a profile (ScanBuilder.profile_spans: 2-D, so the columns are a view, not a stack)
    Y = np.asarray(rows_y)[:, c0:c1].astype(np.float64, copy=False)
    Z = np.asarray(rows_z)[:, c0:c1].astype(np.float64, copy=False)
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


# A straight rim's cells within this of the outline's extreme fix its line; a round rim of radius r departs from
# a line by reach^2 / (2 r) there (0.3 mm at r = 15 mm: several cells' worth of curvature, which straight() sees).
CORNER_REACH_MM = 3.0
MIN_EDGE_CELLS = 8
MIN_TURN_DEG = 45.0


def corner(ex: float, ey: float, direction: tuple[float, float], bx: np.ndarray, by: np.ndarray,
           pitch: tuple[float, float]) -> tuple[float, float] | None:
    """Where the outline's two straight edges meet beyond its extreme cell (ex, ey) along `direction`, or None.

    bx, by: the footprint's edge cells (centres). A cell belongs to the footprint when its centre lies on the part,
    so at a corner the outermost cell can lie a cell diagonal or more inside: the edges either side of the extreme
    (cells within CORNER_REACH_MM, each side of the line along `direction` through it) are fitted as lines, each
    moved out by half the depth its edge cells spread over, and intersected. None
    where a side is no straight line (a round rim: its extreme cell is already within a cell of the rim), the two
    lines are too near parallel to meet within reach, or they meet behind the extreme.
    """
    u = np.asarray(direction, float)
    norm = math.hypot(u[0], u[1])
    if norm == 0.0:
        return None
    u = u / norm
    w = np.array([-u[1], u[0]])
    dx, dy = bx - ex, by - ey
    along, across = dx * u[0] + dy * u[1], dx * w[0] + dy * w[1]
    near = (np.hypot(dx, dy) <= CORNER_REACH_MM) & (along <= 0.5 * min(pitch))
    cell = math.hypot(*pitch)
    lines = []
    for side in (1.0, -1.0):
        pick = near & (side * across > cell)
        if pick.sum() < MIN_EDGE_CELLS:
            return None
        line = straight(bx[pick], by[pick], pitch)
        if line is None:
            return None
        (px, py), (nx, ny) = line
        if nx * u[0] + ny * u[1] < 0:  # the normal pointing out of the part, along the extreme's direction
            nx, ny = -nx, -ny
        # an edge cell is one with a 4-neighbour off the footprint: its centre lies 0 to max(|nx| px, |ny| py)
        # inside the edge, uniformly
        shift = 0.5 * max(abs(nx) * pitch[0], abs(ny) * pitch[1])
        lines.append((nx, ny, nx * px + ny * py + shift))
    (n1x, n1y, c1), (n2x, n2y, c2) = lines
    # a corner turns the outline by at least MIN_TURN_DEG between its edges; a round rim's lines within the reach
    # turn by reach / radius (less for any radius above reach / 45 deg = 3.8 mm)
    det = n1x * n2y - n1y * n2x
    if abs(det) < math.sin(math.radians(MIN_TURN_DEG)):
        return None
    cx, cy = (c1 * n2y - c2 * n1y) / det, (n1x * c2 - n2x * c1) / det
    ahead = (cx - ex) * u[0] + (cy - ey) * u[1]
    if not (0.0 <= ahead and math.hypot(cx - ex, cy - ey) <= CORNER_REACH_MM):
        return None
    return float(cx), float(cy)


def straight(x: np.ndarray, y: np.ndarray, pitch: tuple[float, float]):
    """((x, y) on it, unit normal) of the line through edge cells, or None where they curve: a parabola across the
    line explains them better than the line by more than 3 sd of its curvature (the cells' scatter about a straight
    edge is their lattice's: uniform over a cell)."""
    # cells of the other edge near the corner (or a stray cell past the rim) lie off the line by more than a
    # cell's lattice allows: dropped, the line refitted
    keep = np.ones(len(x), bool)
    for _ in range(4):
        if keep.sum() < MIN_EDGE_CELLS:
            return None
        mx, my = float(x[keep].mean()), float(y[keep].mean())
        dx, dy = x[keep] - mx, y[keep] - my
        # the principal axis of the cells (closed form: a 2 x 2 scatter's eigenvector)
        angle = 0.5 * math.atan2(2.0 * float(dx @ dy), float(dx @ dx) - float(dy @ dy))
        t_dir, n_dir = (math.cos(angle), math.sin(angle)), (-math.sin(angle), math.cos(angle))
        new = np.abs((x - mx) * n_dir[0] + (y - my) * n_dir[1]) <= math.hypot(*pitch)
        if np.array_equal(new, keep):
            break
        keep = new
    x, y = x[keep], y[keep]
    if len(x) < MIN_EDGE_CELLS:
        return None
    t = (x - mx) * t_dir[0] + (y - my) * t_dir[1]
    d = (x - mx) * n_dir[0] + (y - my) * n_dir[1]
    if np.ptp(t) < 4 * min(pitch):
        return None
    design = np.column_stack([np.ones(len(t)), t, t * t])
    normal = design.T @ design
    try:
        coef = np.linalg.solve(normal, design.T @ d)
        inv22 = float(np.linalg.solve(normal, np.array([0.0, 0.0, 1.0]))[2])
    except np.linalg.LinAlgError:
        return None
    residual = d - design @ coef
    dof = max(len(t) - 3, 1)
    var2 = inv22 * max(float(residual @ residual) / dof, (min(pitch) ** 2) / 12.0)
    if abs(coef[2]) > 3.0 * math.sqrt(max(var2, 0.0)):
        return None
    # cells from more than one edge (a part narrower than the reach) scatter wider than one cell's lattice
    if math.sqrt(float(np.mean(residual ** 2))) > 0.5 * math.hypot(*pitch):
        return None
    return (mx, my), (float(n_dir[0]), float(n_dir[1]))


# The shadow side's circle: the top samples within this share of its radius of the circle's axis place it along the
# belt (further out a sample's place on the circle moves more with the radius's error).
ROUND_REACH = 0.7
MIN_ROUND_ROWS = 12
# A circle: this share of the lit half's row ends lie within ROUND_CELLS of it (a cell of the lattice and the lit
# rim's one-cell halo, flank.py); the lit half of a box or a wedge leaves its corners millimetres off.
ROUND_KEPT = 0.9
ROUND_CELLS = 2.0
PROBE_FRAMES = 2


def shadow_circle(plane, cols: slice, xs: np.ndarray, ys: np.ndarray, mask: np.ndarray, profiles, *, sheet_s: float,
                  tolerance_mm: float, edge_mm: float, pitch: tuple[float, float]):
    """(cx, cy, radius) of a round rim whose side in laser shadow the profiles bound, or None where the footprint's
    outline is no circle.

    The map ends a top in laser shadow at a step split, half way between its last sample and the next frame's sheet
    (up to a few millimetres apart on a steep top), the same for every column one frame pair holds. A round rim
    is seen elsewhere: its sides along the belt are sharp to a column, so the row ends on the lit half fix the
    circle's x and radius (an algebraic fit, row ends off it by more than 3 robust sigmas dropped; no circle
    unless ROUND_KEPT of them lie within ROUND_CELLS of it and its radius is about half the widest row). Every
    profile sample on the top (on or above the plane, less tolerance_mm: a partial sheet at the rim stands above it)
    lies inside the rim, so the circle is no further in than the outermost sample allows once the circle's curve is
    added; where the rim crosses frame after frame's sheet towards its sides, that sample lies at the rim.
    plane(x, y): the fitted top's height; sheet_s: ScanBuilder.sheet_s (dy/dz along the sheet: the light falls
    towards +y where it is negative, so the shadow lies there).
    """
    px = pitch[0]
    if profiles is None or not len(profiles[1]) or len(ys) < 2 or not np.isfinite(sheet_s) or sheet_s == 0.0:
        return None
    shadow = 1.0 if sheet_s < 0 else -1.0
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) < 2 * MIN_ROUND_ROWS:
        return None
    first = mask.argmax(axis=1)
    last = mask.shape[1] - 1 - mask[:, ::-1].argmax(axis=1)
    width = np.where(mask.any(axis=1), last - first + 1, 0)
    r0 = 0.5 * float(width.max()) * px
    middle = float((mask * ys[:, None]).sum() / mask.sum())
    lit = rows[shadow * (ys[rows] - middle) <= 0]
    if len(lit) < MIN_ROUND_ROWS:
        return None
    # a footprint cell is one whose centre lies on the part: a row's end cell lies 0 to a cell inside its side
    x = np.concatenate([xs[first[lit]] - 0.5 * px, xs[last[lit]] + 0.5 * px])
    y = np.concatenate([ys[lit], ys[lit]])
    keep = np.ones(len(x), bool)
    for _ in range(2):  # fitted, strays dropped, refitted
        # x^2 + y^2 = 2 a x + 2 b y + c about the points' mean (Kasa's algebraic fit): centred, its normal
        # equations split into a 2 x 2 for the centre and the mean of u^2 + v^2 for c
        mx, my = float(x[keep].mean()), float(y[keep].mean())
        u, v = x[keep] - mx, y[keep] - my
        w = u * u + v * v
        suu, suv, svv = float(u @ u), float(u @ v), float(v @ v)
        det = suu * svv - suv * suv
        if det <= 0.0:  # the row ends on one line: no circle
            return None
        uw, vw = 0.5 * float(u @ w), 0.5 * float(v @ w)
        a, b = (svv * uw - suv * vw) / det, (suu * vw - suv * uw) / det
        cx, cy = mx + a, my + b
        radius = math.sqrt(max(float(w.mean()) + a * a + b * b, 0.0))
        d = np.abs(np.hypot(x - cx, y - cy) - radius)
        new = d <= max(3.0 * 1.4826 * float(np.median(d[keep])), px)
        if np.array_equal(new, keep) or new.sum() < MIN_ROUND_ROWS:
            break
        keep = new
    if np.mean(d <= ROUND_CELLS * px) < ROUND_KEPT or not (0.8 * r0 <= radius <= 1.25 * r0):
        return None
    # the top samples on the shadow half within ROUND_REACH of the circle's axis (in or next to the footprint, above
    # the rim height)
    near_axis = np.flatnonzero(np.abs(xs - cx) <= ROUND_REACH * radius)
    if not len(near_axis):
        return None
    j0, j1 = int(near_axis[0]), int(near_axis[-1]) + 1
    _, rows_y, rows_z = profiles
    Y = np.asarray(rows_y)[:, cols.start + j0:cols.start + j1]
    Z = np.asarray(rows_z)[:, cols.start + j0:cols.start + j1]
    y_from, y_to = (middle, ys[-1]) if shadow > 0 else (ys[0], middle)
    with np.errstate(invalid="ignore"):
        # the frames whose stripe reaches the top's half: found in the column of the circle's axis, PROBE_FRAMES
        # more either side (a frame's stripe runs across the columns, a few lost where the probe falls); the rest of
        # every frame's rows is never read (issue 16's cut: the scan's whole buffer, cold in memory)
        axis = int(np.argmin(np.abs(xs[j0:j1] - cx)))
        probe_y, probe_z = Y[:, axis], Z[:, axis]
        frames = np.flatnonzero((probe_y >= y_from) & (probe_y <= y_to) & (probe_z > edge_mm))
        if not len(frames):
            return None
        f0, f1 = max(0, int(frames[0]) - PROBE_FRAMES), int(frames[-1]) + PROBE_FRAMES + 1
        Y, Z = Y[f0:f1], Z[f0:f1]
        p, j = np.nonzero((Y >= y_from) & (Y <= y_to))
    sy, sz = Y[p, j].astype(np.float64), Z[p, j].astype(np.float64)
    j = j + j0
    r = np.clip(np.rint((sy - ys[0]) / (ys[1] - ys[0])), 0, len(ys) - 1).astype(np.intp)
    near = mask.copy()
    near[1:] |= mask[:-1]
    near[:-1] |= mask[1:]
    with np.errstate(invalid="ignore"):
        on_top = near[r, j] & (sz > edge_mm) & (sz >= plane(xs[j], sy) - tolerance_mm)
    if not on_top.any():
        return None
    half = np.sqrt(np.maximum(radius ** 2 - (xs[j[on_top]] - cx) ** 2, 0.0))
    out = float(np.max(shadow * sy[on_top] - half))  # shadow x the circle's y: no less than this
    return float(cx), shadow * out, float(radius)

"""Feature vector of one part: its recipe measurements plus a few shape features computed from its height map."""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..parts.measure import SHAPE_TOP_INSET_MM
from .contract import MEASUREMENT_FEATURES

# Heights below this are belt (the belt's own noise is a few tenths of a millimetre).
BELT_LEVEL_MM = 0.8
# Unseen strips up to about this wide inside a part are bridged when finding its footprint.
CLOSE_GAP_MM = 1.5


class FeatureError(ValueError):
    """A part's measurements or patch cannot give a feature vector (missing field, empty patch)."""


def part_features(measurements: dict, patch: np.ndarray, pitch_mm) -> np.ndarray:
    """The float32 vector of one part, in the contract's order (contract.FEATURE_NAMES).

    patch: mm above the belt, NaN where unseen, rows along the motion (y), columns across (x);
    pitch_mm: (x, y) grid pitch, as stripeline.edge.laser.scan.HeightMap.pitch.
    """
    missing = [name for name in MEASUREMENT_FEATURES if name not in measurements]
    if missing:
        raise FeatureError(f"part measurements lack {', '.join(missing)}; the classifier needs {', '.join(MEASUREMENT_FEATURES)}")
    values = [float(measurements[name]) for name in MEASUREMENT_FEATURES]
    shape = shape_features(patch, pitch_mm, max_height_mm=values[0],
                           volume_mm3=values[4], footprint_mm2=values[5])
    return np.asarray(values + list(shape), dtype=np.float32)


def shape_features(patch: np.ndarray, pitch_mm, *, max_height_mm: float, volume_mm3: float,
                   footprint_mm2: float) -> tuple[float, ...]:
    """(plane_range_mm, fill_ratio, top_plane_rms_mm, rect_fill, aspect_ratio, curvature_mm, convexity, plane_share,
    on_plane_range_mm) of the part in `patch`."""
    patch = np.asarray(patch, dtype=np.float32)
    if patch.ndim != 2 or patch.size == 0:
        raise FeatureError(f"part patch must be a non-empty 2-D height map, got shape {patch.shape}")
    pitch_x, pitch_y = _pitch(pitch_mm)
    mask, outline = _part_mask(patch, max(1, int(round(CLOSE_GAP_MM / min(pitch_x, pitch_y)))))
    if not outline:
        raise FeatureError("part patch holds no point above the belt")

    # The fits read the top on a regular sub-grid of at most TOP_SAMPLE_CELLS cells (every step-th row and
    # column): the cost no longer grows with the footprint (issue 16: 2 ms a part at 752x480) and a part
    # gives about the same sample whatever the camera's resolution. The footprint's own figures (area,
    # outline, rectangle, hull, on_plane_range_mm) still use every cell: they are cheap and exact.
    seen = mask & np.isfinite(patch)
    step = _step(np.count_nonzero(mask), FOOTPRINT_SAMPLE_CELLS)
    heights = patch[::step, ::step][seen[::step, ::step]]
    # Against the 99th percentile of the footprint's heights, not max_height_mm: a few spikes
    # (reflections) must not change the shape.
    top_height = float(np.percentile(heights, 99)) if heights.size else 0.0
    fill = volume_mm3 / (footprint_mm2 * top_height) if footprint_mm2 > 0 and top_height > 0 else 0.0

    inset = max(1, int(round(SHAPE_TOP_INSET_MM / min(pitch_x, pitch_y))))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * inset + 1, 2 * inset + 1))
    top = cv2.erode(mask.view(np.uint8), kernel).view(bool) & seen
    if np.count_nonzero(top) < 6:  # too small to shrink: fit what there is
        top = seen
    rows, cols = _sample(top, TOP_SAMPLE_CELLS)
    y = rows * pitch_y
    x = cols * pitch_x
    z = patch[rows, cols].astype(np.float64)
    xm, ym = float(x.mean()), float(y.mean())
    x, y = x - xm, y - ym           # centred: the normal equations stay well conditioned
    design = np.column_stack([x, y, np.ones_like(x)])
    coef, plane_rms = _robust_plane(design, z)

    # A plane's extremes over the footprint, and the footprint's minimum-area rectangle, are those of its
    # outline (same convex hull): a few hundred points instead of every cell.
    points = np.vstack([c.reshape(-1, 2) for c in outline]).astype(np.float64) * np.array([pitch_x, pitch_y])
    # The plane over the footprint's cells, widened by half a cell each way (cells have extent).
    plane = (points[:, 0] - xm) * coef[0] + (points[:, 1] - ym) * coef[1]
    plane_range = float(plane.max() - plane.min()) + abs(coef[0]) * pitch_x + abs(coef[1]) * pitch_y
    (_, _), (w, h), _ = cv2.minAreaRect(points.astype(np.float32))
    # minAreaRect runs through pixel centres; a pixel reaches half a pitch beyond its centre
    # (the rectangle may be turned, so take the mean pitch).
    w += 0.5 * (pitch_x + pitch_y)
    h += 0.5 * (pitch_x + pitch_y)
    rect_area = w * h
    area = np.count_nonzero(mask) * pitch_x * pitch_y
    rect_fill = float(area / rect_area) if rect_area > 0 else 0.0
    aspect = float(max(w, h) / min(w, h)) if min(w, h) > 0 else 1.0
    curvature = _curvature(x, y, z)
    # The hull of the outline's cell centres misses half a cell all round, as the rectangle above does.
    hull = cv2.convexHull(points.astype(np.float32))
    hull_area = cv2.contourArea(hull) + 0.5 * (pitch_x + pitch_y) / 2 * cv2.arcLength(hull, True)
    convexity = float(area / hull_area) if hull_area > 0 else 1.0
    share, on_plane_range = _largest_plane(x, y, z, _cell_noise(patch, top, rows, cols), patch, seen,
                                           (pitch_x, pitch_y), (xm, ym))
    return plane_range, float(fill), plane_rms, rect_fill, aspect, curvature, convexity, share, on_plane_range


# The fits' sample: at most this many cells of the inset top, a regular sub-grid (every step-th row and column).
TOP_SAMPLE_CELLS = 1200
# The footprint's heights (its 99th percentile, for fill_ratio) are read on a sub-grid of at most this many.
FOOTPRINT_SAMPLE_CELLS = 4000


def _step(n: int, limit: int) -> int:
    """The sub-grid step that leaves about `limit` of `n` cells (1: every cell)."""
    return max(1, math.ceil(math.sqrt(n / limit)))


def _sample(cells: np.ndarray, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the `cells` on the sub-grid of every step-th row and column, at most `limit` of them."""
    step = _step(np.count_nonzero(cells), limit)
    while True:  # the step from the count is about right; a shape that packs the grid's rows needs one more
        rows, cols = np.nonzero(cells[::step, ::step])
        if len(rows) <= limit:
            return rows * step, cols * step
        step += 1


def _curvature(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> float:
    """Range over the top's inlier cells of the quadratic terms of a robust fit z ~ plane + a x^2 + b xy + c y^2.

    A planar top (tilted any way, any height) leaves only noise in them (hundredths of a millimetre); a
    spherical top puts its sag there (a dome's cap height, over the inset top). Cells off the fitted
    surface (a reflection's ghost, a spike) are refitted out and do not count, and the range is the 1st to
    99th percentile, so a few cells at the top's edge cannot make it. Coordinates are scaled to the top's
    own extent so the normal equations stay well conditioned at every size.
    """
    if len(z) < 12:
        return 0.0
    s = max(float(np.abs(x).max()), float(np.abs(y).max()), 1e-6)
    u, v = x / s, y / s
    quad = np.column_stack([u * u, u * v, v * v])
    design = np.column_stack([u, v, np.ones_like(u), quad])
    coef, sigma = _robust_plane(design, z, rounds=CURVATURE_ROUNDS)
    inliers = np.abs(z - design @ coef) <= max(4 * sigma, 1e-6)
    if inliers.sum() < 12:
        inliers = np.ones(len(z), dtype=bool)
    sag = quad[inliers] @ coef[3:]
    low, high = np.percentile(sag, [1, 99])
    return float(high - low)


# Robust refits of the quadratic (each leaves out the cells beyond 4 robust sigmas of the last): a ghost over a
# shiny top is shed in the first two or three, a planar or spherical top converges at once.
CURVATURE_ROUNDS = 5

# plane_share: a cell is on the top's plane within this many times the top's cell-to-cell noise, and never
# closer than PLANE_SHARE_FLOOR_MM (the renderer's quietest tops would otherwise ask for hundredths).
PLANE_SHARE_NOISE = 4.0
PLANE_SHARE_FLOOR_MM = 0.25
PLANE_SHARE_TRIALS = 96      # candidate planes through 3 cells each (a fixed RNG: the feature is reproducible)
PLANE_SHARE_SCORED = 600     # sample cells the candidates are scored on (evenly spread over the top), at most


def _largest_plane(x: np.ndarray, y: np.ndarray, z: np.ndarray, noise_mm: float, patch: np.ndarray,
                   seen: np.ndarray, pitch: tuple[float, float], centre: tuple[float, float]) -> tuple[float, float]:
    """(plane_share, on_plane_range_mm): the share of the inset top's sample cells (x, y, z; centred on
    `centre`) on its largest plane (within max(4 x noise, 0.25 mm), vertically), and that plane's range over
    the footprint cells on it (every cell).

    What says "a planar top" when a shiny part's mirror ghost lies over part of it: the ghost's cells are
    off the plane, but the rest of the top is on it to noise level (0.45-1 of the cells seen), whereas no plane
    holds more than a narrow band of a dome's or a sphere's top (under 0.2 of it). The plane is the one
    that holds most cells, not a least-squares one (which a large ghost tilts off the top): candidates
    through three cells each, scored on a spread sample of cells, the best refitted on all its cells.
    The range is read as the pipeline reads a planar top's (parts/measure.py: the plane's extremes over the
    footprint cells on it, widened by a quarter cell each way) but ghost-proof: the ghost's cells are off
    this plane and out of the range, where they are inside the footprint's percentiles.
    """
    n = len(z)
    if n < 12:  # too few cells to tell a plane: nothing against one, and the cells' own spread
        return 1.0, float(z.max() - z.min()) if n else 0.0
    tol = max(PLANE_SHARE_NOISE * float(noise_mm), PLANE_SHARE_FLOOR_MM)
    scored = np.linspace(0, n - 1, min(n, PLANE_SHARE_SCORED)).astype(np.int64)
    sx, sy, sz = x[scored], y[scored], z[scored]
    pick = np.random.default_rng(0).integers(0, len(scored), size=(PLANE_SHARE_TRIALS, 3))
    px, py, pz = sx[pick], sy[pick], sz[pick]                        # (T, 3 points) each
    ux, uy, uz = px[:, 1] - px[:, 0], py[:, 1] - py[:, 0], pz[:, 1] - pz[:, 0]
    vx, vy, vz = px[:, 2] - px[:, 0], py[:, 2] - py[:, 0], pz[:, 2] - pz[:, 0]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx  # the normal: u x v
    good = np.abs(nz) > 1e-9 * (np.abs(nx) + np.abs(ny) + np.abs(nz) + 1e-12)
    if not good.any():  # every cell on one line (a one-cell ridge): no plane to find, as above
        return 1.0, float(z.max() - z.min())
    # Each candidate as z = a x + b y + c: all of them at every scored cell in one product.
    a, b = -nx[good] / nz[good], -ny[good] / nz[good]
    planes = np.column_stack([a, b, pz[good, 0] - a * px[good, 0] - b * py[good, 0]])
    off = planes @ np.stack([sx, sy, np.ones_like(sx)])
    off -= sz
    best = int(np.argmax(np.count_nonzero(np.abs(off, out=off) <= tol, axis=1)))
    design = np.column_stack([x, y, np.ones_like(x)])
    coef = planes[best]
    keep = np.abs(z - design @ coef) <= tol
    for _ in range(3):  # refit on the plane's own cells: the three cells' noise does not set the plane
        if np.count_nonzero(keep) < 6:
            break
        kept = design[keep]
        try:  # normal equations (centred: well conditioned)
            coef = np.linalg.solve(kept.T @ kept, kept.T @ z[keep])
        except np.linalg.LinAlgError:  # the kept cells on one line: keep the last plane
            break
        new_keep = np.abs(z - design @ coef) <= tol
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    # The plane over every footprint cell: a row term plus a column term (the grid is regular).
    along = ((np.arange(patch.shape[0]) * pitch[1] - centre[1]) * coef[1] + coef[2]).astype(np.float32)
    across = ((np.arange(patch.shape[1]) * pitch[0] - centre[0]) * coef[0]).astype(np.float32)
    at = np.add.outer(along, across)
    off = patch - at
    on = np.abs(off, out=off) <= np.float32(tol)   # an unseen (NaN) cell is never on it
    on &= seen
    values = at[on] if np.count_nonzero(on) >= 10 else at[seen]
    on_plane_range = float(values.max() - values.min()) + 0.5 * (abs(coef[0]) * pitch[0] + abs(coef[1]) * pitch[1])
    return float(keep.mean()), on_plane_range


def _cell_noise(patch: np.ndarray, top: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> float:
    """The top's cell-to-cell noise (mm): robust spread of second differences along rows and columns at the
    top's sample cells (rows, cols), between their neighbours on the full grid, which a plane cancels exactly
    and a smooth curve nearly (a dome's sag changes by hundredths from one cell to the next)."""
    inside = (rows >= 1) & (rows < top.shape[0] - 1) & (cols >= 1) & (cols < top.shape[1] - 1)
    r, c = rows[inside], cols[inside]
    if len(r) < 10:
        return 0.0
    z = patch
    values = []
    for dr, dc in ((1, 0), (0, 1)):
        ok = top[r - dr, c - dc] & top[r + dr, c + dc]
        rr, cc = r[ok], c[ok]
        values.append(z[rr - dr, cc - dc].astype(np.float64) - 2 * z[rr, cc] + z[rr + dr, cc + dc])
    second = np.concatenate(values)
    if len(second) < 10:
        return 0.0
    return float(1.4826 * _median(np.abs(second)) / math.sqrt(6.0))  # var(z[i+1]-2z[i]+z[i-1]) = 6 var(z)


def _robust_plane(design: np.ndarray, z: np.ndarray, rounds: int = 3) -> tuple[np.ndarray, float]:
    """Least-squares fit refitted without outliers; (coefficients, robust RMS of the residual).

    Isolated spikes (a reflection mistaken for the stripe) must not make a planar top look curved,
    so the spread is 1.4826 * median absolute residual (the RMS for Gaussian noise), and cells beyond
    4 of those are left out of the next fit. A curved top has a wide residual everywhere and keeps it.
    """
    keep = None                   # None: every cell kept
    kept, z_kept = design, z
    coef = np.zeros(design.shape[1])
    sigma = 0.0
    for _ in range(rounds):
        # Normal equations (the design is centred, so they are well conditioned).
        try:
            coef = np.linalg.solve(kept.T @ kept, kept.T @ z_kept)
        except np.linalg.LinAlgError:  # all cells on one line: no plane to fit
            coef = np.linalg.lstsq(kept, z_kept, rcond=None)[0]
        off = np.abs(z - design @ coef)
        kept_off = off if keep is None else off[keep]
        sigma = float(1.4826 * _median(kept_off))
        new_keep = off <= max(4 * sigma, 1e-6)
        kept_n = int(np.count_nonzero(new_keep))
        if kept_n < 6 or (kept_n == len(z) if keep is None else np.array_equal(new_keep, keep)):
            break
        keep = new_keep
        kept, z_kept = design[keep], z[keep]
    return coef, sigma


def _median(values: np.ndarray) -> float:
    """The median of `values` (not changed), by one partial sort (np.median also checks for NaN and averages
    the two middle values: a sample's median needs neither)."""
    middle = len(values) // 2
    return float(np.partition(values, middle)[middle])


def _pitch(pitch_mm) -> tuple[float, float]:
    """(x, y) pitch as HeightMap.pitch gives it: x across the belt (columns), y along the motion (rows)."""
    try:
        pitch_x, pitch_y = (float(p) for p in pitch_mm)
    except (TypeError, ValueError):
        raise FeatureError(f"pitch_mm must be two numbers (x across, y along the belt), got {pitch_mm!r}") from None
    if not (pitch_x > 0 and pitch_y > 0 and math.isfinite(pitch_x) and math.isfinite(pitch_y)):
        raise FeatureError(f"pitch_mm must be positive, got {pitch_mm!r}")
    return pitch_x, pitch_y


def _part_mask(patch: np.ndarray, gap_px: int) -> tuple[np.ndarray, list]:
    """(mask, outline): the largest connected region above the belt (a patch may clip a neighbour's edge),
    unseen gaps closed, and its outer contour(s) (cv2.findContours; none: no region)."""
    above = np.isfinite(patch) & (patch > BELT_LEVEL_MM)
    # Close unseen strips across the part (laser shadow, occlusion) so they do not split it.
    kernel = np.ones((2 * gap_px + 1, 2 * gap_px + 1), np.uint8)
    padded = cv2.copyMakeBorder(above.astype(np.uint8), gap_px, gap_px, gap_px, gap_px, cv2.BORDER_CONSTANT, 0)
    filled = np.ascontiguousarray(cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kernel)[gap_px:-gap_px, gap_px:-gap_px])
    # One region (the usual case) is the closed map itself, and its outline is found on the way: in RETR_CCOMP
    # every 8-connected region, an island inside another's hole too, has a contour of its own at the top level.
    contours, hierarchy = cv2.findContours(filled, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    outer = [c for c, h in zip(contours, hierarchy[0]) if h[3] < 0] if contours else []
    if len(outer) <= 1:
        return filled.view(bool), outer
    count, labels, stats, _ = cv2.connectedComponentsWithStats(filled, connectivity=8)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    mask = labels == biggest
    outline, _ = cv2.findContours(mask.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return mask, list(outline)

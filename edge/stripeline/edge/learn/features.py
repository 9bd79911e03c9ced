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
    mask = _part_mask(patch, max(1, int(round(CLOSE_GAP_MM / min(pitch_x, pitch_y)))))
    if not mask.any():
        raise FeatureError("part patch holds no point above the belt")

    # Against the 99th percentile of the footprint's heights, not max_height_mm: a few spikes
    # (reflections) must not change the shape.
    heights = patch[mask & np.isfinite(patch)]
    top_height = float(np.percentile(heights, 99)) if heights.size else 0.0
    fill = volume_mm3 / (footprint_mm2 * top_height) if footprint_mm2 > 0 and top_height > 0 else 0.0

    inset = max(1, int(round(SHAPE_TOP_INSET_MM / min(pitch_x, pitch_y))))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * inset + 1, 2 * inset + 1))
    top = cv2.erode(mask.astype(np.uint8), kernel).astype(bool) & np.isfinite(patch)
    if top.sum() < 6:  # too small to shrink: fit what there is
        top = mask & np.isfinite(patch)
    rows, cols = np.nonzero(top)
    y = rows * pitch_y
    x = cols * pitch_x
    z = patch[rows, cols].astype(np.float64)
    design = np.column_stack([x - x.mean(), y - y.mean(), np.ones_like(x)])
    coef, plane_rms = _robust_plane(design, z)

    # A plane's extremes over the footprint, and the footprint's minimum-area rectangle, are those of its
    # outline (same convex hull): a few hundred points instead of every cell.
    outline, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    points = np.vstack([c.reshape(-1, 2) for c in outline]).astype(np.float64) * np.array([pitch_x, pitch_y])
    # The plane over the footprint's cells, widened by half a cell each way (cells have extent).
    plane = (points[:, 0] - x.mean()) * coef[0] + (points[:, 1] - y.mean()) * coef[1]
    plane_range = float(plane.max() - plane.min()) + abs(coef[0]) * pitch_x + abs(coef[1]) * pitch_y
    (_, _), (w, h), _ = cv2.minAreaRect(points.astype(np.float32))
    # minAreaRect runs through pixel centres; a pixel reaches half a pitch beyond its centre
    # (the rectangle may be turned, so take the mean pitch).
    w += 0.5 * (pitch_x + pitch_y)
    h += 0.5 * (pitch_x + pitch_y)
    rect_area = w * h
    rect_fill = float(np.count_nonzero(mask) * pitch_x * pitch_y / rect_area) if rect_area > 0 else 0.0
    aspect = float(max(w, h) / min(w, h)) if min(w, h) > 0 else 1.0
    curvature = _curvature(x - x.mean(), y - y.mean(), z)
    # The hull of the outline's cell centres misses half a cell all round, as the rectangle above does.
    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    hull_area = cv2.contourArea(hull.astype(np.float32)) + 0.5 * (pitch_x + pitch_y) / 2 * cv2.arcLength(hull.astype(np.float32), True)
    convexity = float(np.count_nonzero(mask) * pitch_x * pitch_y / hull_area) if hull_area > 0 else 1.0
    share, on_plane_range = _largest_plane(x, y, z, _cell_noise(patch, top), patch, mask, (pitch_x, pitch_y))
    return plane_range, float(fill), plane_rms, rect_fill, aspect, curvature, convexity, share, on_plane_range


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
    coef, sigma = _robust_plane(design, z, rounds=8)
    inliers = np.abs(z - design @ coef) <= max(4 * sigma, 1e-6)
    if inliers.sum() < 12:
        inliers = np.ones(len(z), dtype=bool)
    sag = quad[inliers] @ coef[3:]
    low, high = np.percentile(sag, [1, 99])
    return float(high - low)


# plane_share: a cell is on the top's plane within this many times the top's cell-to-cell noise, and never
# closer than PLANE_SHARE_FLOOR_MM (the renderer's quietest tops would otherwise ask for hundredths).
PLANE_SHARE_NOISE = 4.0
PLANE_SHARE_FLOOR_MM = 0.25
PLANE_SHARE_TRIALS = 96      # candidate planes through 3 cells each (a fixed RNG: the feature is reproducible)
PLANE_SHARE_SCORED = 800     # cells the candidates are scored on (evenly spread over the top), at most
NOISE_CELLS = 4000           # top cells the noise is read at, at most


def _largest_plane(x: np.ndarray, y: np.ndarray, z: np.ndarray, noise_mm: float, patch: np.ndarray,
                   mask: np.ndarray, pitch: tuple[float, float]) -> tuple[float, float]:
    """(plane_share, on_plane_range_mm): the share of the inset top's cells (x, y, z) on its largest plane
    (within max(4 x noise, 0.25 mm), vertically), and that plane's range over the footprint cells on it.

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
    p = np.stack([sx[pick], sy[pick], sz[pick]], axis=-1)           # (T, 3 points, xyz)
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])          # (T, 3)
    good = np.abs(normal[:, 2]) > 1e-9 * (np.abs(normal).sum(axis=1) + 1e-12)
    if not good.any():  # every cell on one line (a one-cell ridge): no plane to find, as above
        return 1.0, float(z.max() - z.min())
    normal, origin = normal[good], p[good, 0]
    gx, gy = -normal[:, 0] / normal[:, 2], -normal[:, 1] / normal[:, 2]
    at = origin[:, 2:3] + gx[:, None] * (sx[None, :] - origin[:, 0:1]) + gy[:, None] * (sy[None, :] - origin[:, 1:2])
    best = int(np.argmax((np.abs(sz[None, :] - at) <= tol).sum(axis=1)))
    residual = z - (origin[best, 2] + gx[best] * (x - origin[best, 0]) + gy[best] * (y - origin[best, 1]))
    keep = np.abs(residual) <= tol
    xm, ym = float(x.mean()), float(y.mean())
    design = np.column_stack([x - xm, y - ym, np.ones_like(x)])
    coef = np.array([gx[best], gy[best], origin[best, 2] + gx[best] * (xm - origin[best, 0]) + gy[best] * (ym - origin[best, 1])])
    for _ in range(3):  # refit on the plane's own cells: the three cells' noise does not set the plane
        if keep.sum() < 6:
            break
        kept = design[keep]
        coef = np.linalg.lstsq(kept.T @ kept, kept.T @ z[keep], rcond=None)[0]  # normal equations (centred: well conditioned)
        new_keep = np.abs(z - design @ coef) <= tol
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    rows, cols = np.nonzero(mask & np.isfinite(patch))
    at = (cols * pitch[0] - xm) * coef[0] + (rows * pitch[1] - ym) * coef[1] + coef[2]
    on = np.abs(patch[rows, cols] - at) <= tol
    at = at[on] if on.sum() >= 10 else at
    on_plane_range = float(at.max() - at.min()) + 0.5 * (abs(coef[0]) * pitch[0] + abs(coef[1]) * pitch[1])
    return float(keep.mean()), on_plane_range


def _cell_noise(patch: np.ndarray, top: np.ndarray) -> float:
    """The top's cell-to-cell noise (mm): robust spread of second differences along rows and columns at up
    to NOISE_CELLS top cells (evenly spread), which a plane cancels exactly and a smooth curve nearly (a
    dome's sag changes by hundredths from one cell to the next)."""
    rows, cols = np.nonzero(top[1:-1, 1:-1])
    if len(rows) < 10:
        return 0.0
    pick = np.linspace(0, len(rows) - 1, min(len(rows), NOISE_CELLS)).astype(np.int64)
    r, c = rows[pick] + 1, cols[pick] + 1
    z = patch
    values = []
    for dr, dc in ((1, 0), (0, 1)):
        ok = top[r - dr, c - dc] & top[r + dr, c + dc]
        rr, cc = r[ok], c[ok]
        values.append(z[rr - dr, cc - dc].astype(np.float64) - 2 * z[rr, cc] + z[rr + dr, cc + dc])
    second = np.concatenate(values)
    if len(second) < 10:
        return 0.0
    return float(1.4826 * np.median(np.abs(second)) / math.sqrt(6.0))  # var(z[i+1]-2z[i]+z[i-1]) = 6 var(z)


def _robust_plane(design: np.ndarray, z: np.ndarray, rounds: int = 3) -> tuple[np.ndarray, float]:
    """Least-squares plane refitted without outliers; (coefficients, robust RMS of the residual).

    Isolated spikes (a reflection mistaken for the stripe) must not make a planar top look curved,
    so the spread is 1.4826 * median absolute residual (the RMS for Gaussian noise), and cells beyond
    4 of those are left out of the next fit. A curved top has a wide residual everywhere and keeps it.
    """
    # Speed (issue 16) without changing a value: the same fits on the same cells in the same layout (the kept
    # rows gathered by np.compress, a C-contiguous copy like design[keep]; the first round uses all of them,
    # and the residual's absolute value is taken once per round); a test holds it equal to the previous code.
    keep = None                   # None: every cell kept
    kept, z_kept = design, z
    coef = np.zeros(3)
    sigma = 0.0
    for _ in range(rounds):
        # Normal equations: a 3x3 solve (the design is centred, so they are well conditioned).
        try:
            coef = np.linalg.solve(kept.T @ kept, kept.T @ z_kept)
        except np.linalg.LinAlgError:  # all cells on one line: no plane to fit
            coef = np.linalg.lstsq(kept, z_kept, rcond=None)[0]
        off = np.abs(z - design @ coef)
        sigma = float(1.4826 * np.median(off if keep is None else np.compress(keep, off), overwrite_input=keep is not None))
        new_keep = off <= max(4 * sigma, 1e-6)
        kept_n = int(np.count_nonzero(new_keep))
        if kept_n < 6 or (kept_n == len(z) if keep is None else np.array_equal(new_keep, keep)):
            break
        keep = new_keep
        kept, z_kept = np.compress(keep, design, axis=0), np.compress(keep, z)
    return coef, sigma


def _pitch(pitch_mm) -> tuple[float, float]:
    """(x, y) pitch as HeightMap.pitch gives it: x across the belt (columns), y along the motion (rows)."""
    try:
        pitch_x, pitch_y = (float(p) for p in pitch_mm)
    except (TypeError, ValueError):
        raise FeatureError(f"pitch_mm must be two numbers (x across, y along the belt), got {pitch_mm!r}") from None
    if not (pitch_x > 0 and pitch_y > 0 and math.isfinite(pitch_x) and math.isfinite(pitch_y)):
        raise FeatureError(f"pitch_mm must be positive, got {pitch_mm!r}")
    return pitch_x, pitch_y


def _part_mask(patch: np.ndarray, gap_px: int) -> np.ndarray:
    """The largest connected region above the belt (a patch may clip a neighbour's edge), unseen gaps closed."""
    above = np.isfinite(patch) & (patch > BELT_LEVEL_MM)
    # Close unseen strips across the part (laser shadow, occlusion) so they do not split it.
    kernel = np.ones((2 * gap_px + 1, 2 * gap_px + 1), np.uint8)
    padded = cv2.copyMakeBorder(above.astype(np.uint8), gap_px, gap_px, gap_px, gap_px, cv2.BORDER_CONSTANT, 0)
    filled = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kernel)[gap_px:-gap_px, gap_px:-gap_px]
    count, labels, stats, _ = cv2.connectedComponentsWithStats(filled, connectivity=8)
    if count <= 1:
        return np.zeros_like(above)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == biggest

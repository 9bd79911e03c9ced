"""A part's measurements from its height-map footprint: heights, top surface range and slope, volume, area.

The top surface is the footprint eroded by TOP_INSET_MM (edge cells mix wall, belt and top). Its spread
is the 1st-99th percentile range and its slope the tilt of its least-squares plane. The maximum height of a
planar top (plane residual below PLANAR_RMS_MM) is that plane's maximum over the footprint cells that lie
on it, rim cells taken half a cell further out along the tilt, so neither noise nor the rim's mixed cells
bias it; for a curved top it is the maximum of the top after a 3x3 mean (noise would bias a raw maximum
upwards).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from ..laser.scan import HeightMap
from .segment import Region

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
PLANAR_RMS_MM = 0.12


def _filled(z: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Heights on the footprint with unseen cells given their nearest seen neighbour's height."""
    seen = np.isfinite(z) & mask
    if seen.all() or not seen.any():
        return np.where(seen, z, 0.0)
    _, (ri, ci) = ndimage.distance_transform_edt(~seen, return_indices=True)
    return z[ri, ci]


def measure(heightmap: HeightMap, region: Region) -> dict:
    """The issue's measurements (mm, mm^2, mm^3, degrees) for one segmented part."""
    px, py = heightmap.pitch
    z = region.patch(heightmap).astype(np.float64)
    mask = region.mask
    rows = heightmap.ys[region.rows]
    cols = heightmap.xs[region.cols]
    yy, xx = np.meshgrid(rows, cols, indexing="ij")
    cell = px * py
    filled = _filled(z, mask)
    heights = filled[mask]
    footprint = float(mask.sum() * cell)
    volume = float(np.clip(heights, 0.0, None).sum() * cell)

    inset = max(1, int(round(TOP_INSET_MM / min(px, py))))
    top = ndimage.binary_erosion(mask, structure=np.ones((3, 3), bool), iterations=inset) & np.isfinite(z)
    if top.sum() < 6:  # a tiny part: use what there is
        top = mask & np.isfinite(z)
    tz, tx, ty = z[top], xx[top], yy[top]
    lo, hi = np.percentile(tz, [1, 99])
    design = np.column_stack([tx - tx.mean(), ty - ty.mean(), np.ones(len(tx))])
    coef, *_ = np.linalg.lstsq(design, tz, rcond=None)
    residual = tz - design @ coef
    rms = float(np.sqrt(np.mean(residual ** 2)))
    slope = math.degrees(math.atan(math.hypot(coef[0], coef[1])))

    if rms <= PLANAR_RMS_MM:
        # the plane's maximum over footprint cells that sit on it (not wall, belt or blended rim cells)
        plane = (xx - tx.mean()) * coef[0] + (yy - ty.mean()) * coef[1] + coef[2]
        with np.errstate(invalid="ignore"):
            on_plane = mask & np.isfinite(z) & (np.abs(z - plane) <= max(3.0 * rms, 0.15))
        # A rim cell's centre lies 0 to 1 cell inside the true rim (cells past it are belt or mixed and
        # were dropped): half a cell further along the tilt is, on average, the rim itself.
        padded = np.pad(on_plane, 1)
        inner = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
        reach = 0.5 * (abs(coef[0]) * px + abs(coef[1]) * py)
        lifted = plane + np.where(on_plane & ~inner, reach, 0.0)
        max_height = float(lifted[on_plane].max()) if on_plane.any() else float(tz.max())
    else:
        weight = top.astype(np.float64)
        num = ndimage.uniform_filter(np.where(top, z, 0.0), 3, mode="constant")
        den = ndimage.uniform_filter(weight, 3, mode="constant")
        smooth = np.where(top & (den > 0.5), num / np.maximum(den, 1e-9), -np.inf)
        max_height = float(smooth.max()) if np.isfinite(smooth.max()) else float(tz.max())

    return {
        "max_height_mm": max_height,
        "mean_height_mm": volume / footprint if footprint else 0.0,
        "top_range_mm": float(hi - lo),
        "slope_deg": slope,
        "volume_mm3": volume,
        "footprint_mm2": footprint,
        "centroid_mm": [float(xx[mask].mean()), float(yy[mask].mean())],
    }

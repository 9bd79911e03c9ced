"""Stripe pixels -> 3-D points: undistort, meet the light sheet, express in the belt frame, place by encoder.

The ray/plane geometry depends only on the pixel, so it is done once per calibration into a lookup
table (belt-frame x, y, z for every pixel centre); a frame's sub-pixel peaks then interpolate linearly
between the two rows around each peak (the map is smooth: the interpolation error is far below 1 um).
"""

from __future__ import annotations

import numpy as np

from ..calibration import Calibration, intersect_plane
from .geometry import BeltMap


class Triangulator:
    """Per-calibration lookup table turning (column, sub-pixel row) peaks into map-frame points."""

    def __init__(self, calibration: Calibration, along: str = "columns") -> None:
        self.calibration = calibration
        self.belt_map = BeltMap(calibration)
        self.along = along
        width, height = calibration.image_size
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        pixels = np.column_stack([u.ravel(), v.ravel()])
        points = intersect_plane(calibration.rays(pixels), calibration.laser_plane)
        belt = self.belt_map.belt_frame(points)
        # Rays that meet the sheet behind the camera are meaningless: mark them NaN.
        belt[points[:, 2] <= 0] = np.nan
        if along == "columns":
            # lut[i, j] for peak position i (row) in column j
            self.lut = belt.reshape(height, width, 3).astype(np.float64)
        else:
            self.lut = belt.reshape(height, width, 3).transpose(1, 0, 2).copy()
        self.n_positions, self.n_lines = self.lut.shape[:2]

    def belt_points(self, position: np.ndarray) -> np.ndarray:
        """Peak positions (n_lines,), NaN = none -> belt-frame points (n_lines, 3) at the exposure instant."""
        pos = np.asarray(position, dtype=np.float64)
        valid = np.isfinite(pos)
        p = np.where(valid, pos, 0.0)
        p = np.clip(p, 0.0, self.n_positions - 1.000001)
        i0 = p.astype(np.intp)
        frac = (p - i0)[:, None]
        lines = np.arange(self.n_lines)
        out = self.lut[i0, lines] * (1.0 - frac) + self.lut[i0 + 1, lines] * frac
        out[~valid] = np.nan
        return out

    def map_points(self, position: np.ndarray, encoder) -> np.ndarray:
        """Peak positions -> map-frame points (n_lines, 3): x across, y along the belt, z height (mm)."""
        return self.belt_map.belt_to_map(self.belt_points(position), encoder)

"""Which tops are measured as planes (parts.measure): the shape beyond a plane decides, not the top's noise."""

import math

import numpy as np
import pytest

from stripeline.edge.laser.scan import HeightMap
from stripeline.edge.parts.measure import curvature, fit_plane, measure
from stripeline.edge.parts.segment import segment

PITCH = (0.2, 0.4)


def tilted_box(noise_mm: float, seed: int):
    """A 30 x 24 mm box 12 mm high, its top rising 0.3 along x and 0.2 along y, cell noise noise_mm; the map and the
    true (max height, top range) over the true footprint."""
    rng = np.random.default_rng(seed)
    xs = np.arange(220) * PITCH[0]
    ys = np.arange(110) * PITCH[1]
    x, y = np.meshgrid(xs, ys)
    x0, x1, y0, y1 = 7.05, 37.05, 7.1, 31.1
    inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    top = 12.0 + 0.3 * (x - cx) + 0.2 * (y - cy)
    z = np.where(inside, top + rng.normal(0.0, noise_mm, x.shape), rng.normal(0.0, 0.02, x.shape))
    hi = 12.0 + 0.3 * (x1 - cx) + 0.2 * (y1 - cy)
    lo = 12.0 + 0.3 * (x0 - cx) + 0.2 * (y0 - cy)
    return HeightMap(z.astype(np.float32), 0.0, 0.0, PITCH), hi, hi - lo


def test_a_noisy_planar_top_is_measured_as_its_plane():
    """Cell noise 0.15 mm (a dark top, envelope seed 1026's wedge reads 0.137 mm RMS about its plane): still a plane.
    Before, the residual's RMS itself (above 0.12 mm) sent it to the robust percentiles: its range read the top's
    inset (and the noise's tails), 0.9 mm off on seed 1026."""
    hm, true_max, true_range = tilted_box(0.15, seed=3)
    (region,) = segment(hm)
    m = measure(hm, region)
    assert m["top_rms_mm"] > 0.12  # the case: noisier than the old residual gate
    assert m["top_model"] == "plane"
    assert m["top_range_mm"] == pytest.approx(true_range, abs=0.15)
    assert m["max_height_mm"] == pytest.approx(true_max, abs=0.1)


def test_a_quiet_plane_shows_no_curvature_and_a_shallow_cap_does():
    """curvature(): about 0 for a plane whatever its noise, about 0.29 x the sagitta for a spherical cap over a disc."""
    rng = np.random.default_rng(8)
    x, y = rng.uniform(-10, 10, (2, 4000))
    keep = np.hypot(x, y) <= 10
    x, y = x[keep], y[keep]
    for noise in (0.0, 0.2):
        z = 5.0 + 0.4 * x - 0.1 * y + rng.normal(0, noise, len(x)) if noise else 5.0 + 0.4 * x - 0.1 * y
        coef, *_ = fit_plane(x, y, z)
        assert curvature(x, y, z, coef) < 0.02
    sagitta = 0.6
    rho = (100 + sagitta ** 2) / (2 * sagitta)  # sphere through the disc's rim, sagitta above it
    z = np.sqrt(rho ** 2 - x ** 2 - y ** 2) - (rho - sagitta) + rng.normal(0, 0.1, len(x))
    coef, *_ = fit_plane(x, y, z)
    assert curvature(x, y, z, coef) == pytest.approx(sagitta / math.sqrt(12.0), rel=0.1)


def test_a_dome_is_still_measured_robustly():
    """A spherical top (sagitta 1.5 mm over a 12 mm radius) with the same noise is no plane."""
    rng = np.random.default_rng(4)
    xs = np.arange(160) * PITCH[0]
    ys = np.arange(80) * PITCH[1]
    x, y = np.meshgrid(xs, ys)
    r2 = (x - 16.0) ** 2 + (y - 16.0) ** 2
    sagitta, radius = 1.5, 12.0
    rho = (radius ** 2 + sagitta ** 2) / (2 * sagitta)
    z = np.where(r2 <= radius ** 2, 8.0 + np.sqrt(np.clip(rho ** 2 - r2, 0, None)) - (rho - sagitta), 0.0)
    z = z + rng.normal(0.0, 0.15, z.shape)
    (region,) = segment(HeightMap(z.astype(np.float32), 0.0, 0.0, PITCH))
    m = measure(HeightMap(z.astype(np.float32), 0.0, 0.0, PITCH), region)
    assert m["top_model"] == "robust"
    assert m["max_height_mm"] == pytest.approx(8.0 + sagitta, abs=0.1)

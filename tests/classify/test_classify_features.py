"""Shape features against analytic height maps: discs, boxes, sloped planes and domes."""

import math

import numpy as np
import pytest

from stripeline.edge.learn.contract import FEATURE_NAMES
from stripeline.edge.learn.features import FeatureError, part_features, shape_features

PITCH = (0.21, 0.3)  # (x across the belt = columns, y along the motion = rows), as HeightMap.pitch


def _grid(size_mm=70.0):
    rows = int(size_mm / PITCH[1])
    cols = int(size_mm / PITCH[0])
    y, x = np.mgrid[0:rows, 0:cols]
    return (x - cols / 2) * PITCH[0], (y - rows / 2) * PITCH[1]


def _features(z):
    seen = np.isfinite(z) & (z > 0.8)
    area = float(seen.sum() * PITCH[0] * PITCH[1])
    volume = float(np.nansum(np.where(seen, z, 0)) * PITCH[0] * PITCH[1])
    return shape_features(z, PITCH, max_height_mm=float(np.nanmax(z)), volume_mm3=volume, footprint_mm2=area)


def test_sloped_cylinder_top_is_planar_and_disc_shaped():
    x, y = _grid()
    rng = np.random.default_rng(0)
    z = np.where(np.hypot(x, y) < 20, 20 + math.tan(math.radians(30)) * x, 0) + rng.normal(0, 0.05, x.shape)
    plane_range, fill, rms, rect_fill, aspect, curvature, convexity = _features(z.astype(np.float32))
    assert plane_range == pytest.approx(40 * math.tan(math.radians(30)), rel=0.02)
    assert rms == pytest.approx(0.05, abs=0.02)
    assert rect_fill == pytest.approx(math.pi / 4, abs=0.03)
    assert aspect == pytest.approx(1.0, abs=0.05)
    assert fill == pytest.approx(20 / (20 + 20 * math.tan(math.radians(30))), abs=0.02)
    assert curvature < 0.05  # a plane, however tilted
    assert convexity == pytest.approx(1.0, abs=0.03)


def test_box_fills_its_rectangle_and_dome_is_curved():
    x, y = _grid()
    box = np.where((abs(x) < 25) & (abs(y) < 12), 15.0, 0.0).astype(np.float32)
    _, _, rms, rect_fill, aspect, curvature, convexity = _features(box)
    assert rect_fill == pytest.approx(1.0, abs=0.03)
    assert aspect == pytest.approx(50 / 24, rel=0.04)
    assert rms < 0.01
    assert curvature < 0.01 and convexity == pytest.approx(1.0, abs=0.03)
    dome = np.sqrt(np.maximum(30.0 ** 2 - x ** 2 - y ** 2, 0)) - 15.0  # a spherical cap 15 mm high
    dome = np.where(dome > 0, dome, 0).astype(np.float32)
    _, fill, rms, _, _, curvature, _ = _features(dome)
    assert rms > 1.0
    assert curvature > 8.0  # most of the cap's 15 mm sag lies inside the inset top
    assert fill == pytest.approx(15 * (3 * 30 - 15) / (3 * (2 * 30 * 15 - 15 ** 2)), abs=0.03)


def test_curvature_is_the_sag_whatever_the_size_and_two_touching_discs_are_not_convex():
    x, y = _grid(130.0)
    for radius, height in ((9.0, 6.0), (28.0, 55.0)):  # the station's smallest and largest parts
        flat = np.where(np.hypot(x, y) < radius, height + 0.3 * x, 0).astype(np.float32)
        assert _features(flat)[5] < 0.05
    # a dome: 25 mm wall with a 3 mm spherical cap on a 20 mm radius
    rho = (20.0 ** 2 + 3.0 ** 2) / 6.0
    dome = np.where(np.hypot(x, y) < 20, 25.0 - rho + 3.0 + np.sqrt(np.maximum(rho ** 2 - x ** 2 - y ** 2, 0)), 0)
    assert 1.5 < _features(dome.astype(np.float32))[5] < 3.0
    pair = np.where((np.hypot(x + 15, y) < 15) | (np.hypot(x - 15, y) < 15), 20.0, 0.0).astype(np.float32)
    # two discs side by side: 2 pi r^2 over their hull pi r^2 + 4 r^2
    assert _features(pair)[6] == pytest.approx(2 * math.pi / (math.pi + 4), abs=0.02)


def test_unseen_shadow_on_top_does_not_change_the_shape():
    x, y = _grid()
    z = np.where(np.hypot(x, y) < 18, 25 + 0.4 * x, 0).astype(np.float32)
    clean = _features(z)
    shadowed = z.copy()
    shadowed[:, (x[0] > 5) & (x[0] < 6)] = np.nan  # a strip the camera did not see
    shadowed[np.hypot(x, y) > 30] = np.nan
    assert np.allclose(_features(shadowed), clean, atol=0.03)


def test_missing_measurement_and_empty_patch_are_clear_errors():
    x, _ = _grid(20)
    with pytest.raises(FeatureError, match="lack slope_deg"):
        part_features({name: 1.0 for name in FEATURE_NAMES[:6] if name != "slope_deg"}, np.ones_like(x), PITCH)
    with pytest.raises(FeatureError, match="no point above the belt"):
        shape_features(np.zeros_like(x), PITCH, max_height_mm=1, volume_mm3=1, footprint_mm2=1)
    with pytest.raises(FeatureError, match="pitch_mm"):
        shape_features(np.ones_like(x), (0.2, -1), max_height_mm=1, volume_mm3=1, footprint_mm2=1)

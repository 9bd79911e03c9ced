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
    plane_range, fill, rms, rect_fill, aspect, curvature, convexity, share, on_plane = _features(z.astype(np.float32))
    assert plane_range == pytest.approx(40 * math.tan(math.radians(30)), rel=0.02)
    assert rms == pytest.approx(0.05, abs=0.02)
    assert rect_fill == pytest.approx(math.pi / 4, abs=0.03)
    assert aspect == pytest.approx(1.0, abs=0.05)
    assert fill == pytest.approx(20 / (20 + 20 * math.tan(math.radians(30))), abs=0.02)
    assert curvature < 0.05  # a plane, however tilted
    assert convexity == pytest.approx(1.0, abs=0.03)
    assert share > 0.95
    # the plane over the footprint cells: the rim's cell centres lie up to a cell inside the true rim
    assert on_plane == pytest.approx(40 * math.tan(math.radians(30)), abs=0.3)


def test_box_fills_its_rectangle_and_dome_is_curved():
    x, y = _grid()
    box = np.where((abs(x) < 25) & (abs(y) < 12), 15.0, 0.0).astype(np.float32)
    _, _, rms, rect_fill, aspect, curvature, convexity, share, on_plane = _features(box)
    assert rect_fill == pytest.approx(1.0, abs=0.03)
    assert aspect == pytest.approx(50 / 24, rel=0.04)
    assert rms < 0.01
    assert curvature < 0.01 and convexity == pytest.approx(1.0, abs=0.03)
    assert share == 1.0 and on_plane < 0.01
    dome = np.sqrt(np.maximum(30.0 ** 2 - x ** 2 - y ** 2, 0)) - 15.0  # a spherical cap 15 mm high
    dome = np.where(dome > 0, dome, 0).astype(np.float32)
    _, fill, rms, _, _, curvature, _, share, _ = _features(dome)
    assert rms > 1.0 and share < 0.2  # no plane holds more than a narrow band of a sphere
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


def test_mirror_ghost_over_a_shiny_top_leaves_it_planar_and_its_range_true():
    """A shiny part's mirror ghost: a third of the top read as a wild surface tens of millimetres off (as
    the pipeline reads it on envelope scenes). The largest plane still holds the rest of the top, and its
    range over the footprint cells on it is the true top's; curvature_mm and the least-squares plane's
    range are thrown by it (why neither is the class feature nor the envelope)."""
    x, y = _grid()
    rng = np.random.default_rng(4)
    inside = np.hypot(x, y) < 18
    clean = np.where(inside, 30 + 0.2 * x, 0) + rng.normal(0, 0.04, x.shape)
    ghost = clean.copy()
    band = inside & (y > 6)
    ghost[band] += 8.0 + 6.0 * np.sin(x[band] * 0.9) + rng.normal(0, 2.0, band.sum())
    c = _features(clean.astype(np.float32))
    g = _features(ghost.astype(np.float32))
    assert c[7] > 0.95 and 0.55 < g[7] < 0.85
    assert g[8] == pytest.approx(36 * 0.2, abs=0.3) and c[8] == pytest.approx(36 * 0.2, abs=0.3)
    assert g[5] > 1.0 and g[0] > c[0] + 1.0


def test_plane_share_does_not_depend_on_size_height_or_tilt_and_is_low_on_every_dome():
    x, y = _grid(130.0)
    rng = np.random.default_rng(5)
    for radius, height, slope in ((9.0, 6.0, 0.0), (28.0, 55.0, 0.7)):  # the station's extremes, tilt up to 35 deg
        flat = np.where(np.hypot(x, y) < radius, height + slope * x, 0) + rng.normal(0, 0.05, x.shape)
        assert _features(flat.astype(np.float32))[7] > 0.9
    for radius, sag in ((10.0, 3.0), (28.0, 3.0), (20.0, 12.0)):  # the generator's shallowest domes and a deep one
        rho = (radius ** 2 + sag ** 2) / (2 * sag)
        dome = np.where(np.hypot(x, y) < radius, 20.0 - rho + sag + np.sqrt(np.maximum(rho ** 2 - x ** 2 - y ** 2, 0)), 0)
        assert _features((dome + rng.normal(0, 0.05, x.shape)).astype(np.float32))[7] < 0.3, (radius, sag)

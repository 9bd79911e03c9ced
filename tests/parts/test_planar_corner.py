"""A planar top's highest point at a corner of its outline (parts.rim.corner, parts.measure): where the edges meet."""

import math

import numpy as np
import pytest

from stripeline.edge.laser.scan import HeightMap
from stripeline.edge.parts.measure import measure
from stripeline.edge.parts.rim import corner
from stripeline.edge.parts.segment import segment

PITCH = (0.2, 0.2)


def rotated_box(angle_deg: float, *, shift=(0.0, 0.0)):
    """A 16 x 12 mm box footprint rotated by angle_deg on a 0.2 mm lattice: (xx, yy, inside, its corners)."""
    xs = np.arange(160) * PITCH[0] + shift[0]
    ys = np.arange(160) * PITCH[1] + shift[1]
    xx, yy = np.meshgrid(xs, ys)
    a = math.radians(angle_deg)
    u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    dx, dy = xx - 16.0, yy - 16.0
    inside = (np.abs(dx * u[0] + dy * u[1]) <= 8.0) & (np.abs(dx * v[0] + dy * v[1]) <= 6.0)
    corners = np.array([[16.0, 16.0] + su * 8.0 * u + sv * 6.0 * v for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    return xx, yy, inside, corners


def edge_cells(inside):
    from scipy import ndimage
    return inside & ~ndimage.binary_erosion(inside)


@pytest.mark.parametrize("angle, shift", [(30.0, (0.0, 0.0)), (17.0, (0.07, 0.13)), (52.0, (0.11, 0.03))])
def test_corner_is_where_the_straight_edges_meet(angle, shift):
    xx, yy, inside, corners = rotated_box(angle, shift=shift)
    k = 2  # the (+u, +v) corner, approached along the diagonal
    direction = corners[k] - np.array([16.0, 16.0])
    e = edge_cells(inside)
    score = np.where(inside, xx * direction[0] + yy * direction[1], -np.inf)
    i = np.unravel_index(np.argmax(score), score.shape)
    c = corner(float(xx[i]), float(yy[i]), tuple(direction), xx[e], yy[e], PITCH)
    assert c is not None
    # the outermost cell is further from it than the estimate (a corner's lattice gap)
    gap = math.hypot(xx[i] - corners[k][0], yy[i] - corners[k][1])
    assert math.hypot(c[0] - corners[k][0], c[1] - corners[k][1]) < min(0.12, gap)


def test_a_round_rim_has_no_corner():
    xs = np.arange(160) * PITCH[0]
    xx, yy = np.meshgrid(xs, xs)
    for radius in (6.0, 9.0, 14.0):
        inside = np.hypot(xx - 16.03, yy - 15.91) <= radius
        e = edge_cells(inside)
        for direction in ((1.0, 0.0), (0.6, 0.8), (-0.3, 0.95)):
            score = np.where(inside, xx * direction[0] + yy * direction[1], -np.inf)
            i = np.unravel_index(np.argmax(score), score.shape)
            assert corner(float(xx[i]), float(yy[i]), direction, xx[e], yy[e], PITCH) is None


def test_a_box_tops_maximum_at_its_corner():
    """Boxes rotated 17-52 deg, their tops rising 0.7 along the diagonal: the highest and lowest points are corners,
    which the lattice's outermost cells miss by up to a cell diagonal. Before: max 0.045-0.08 mm low, range 0.1-0.2 mm
    low here (bench seeds 1063, 1091: a box's max 0.16 mm low); now within 0.02 / 0.03 mm."""
    rng = np.random.default_rng(2)
    for angle, shift in ((30.0, (0.0, 0.0)), (17.0, (0.07, 0.13)), (52.0, (0.11, 0.03))):
        xx, yy, inside, corners = rotated_box(angle, shift=shift)
        direction = corners[2] - np.array([16.0, 16.0])
        g = 0.7 * direction / np.linalg.norm(direction)
        top = 10.0 + g[0] * (xx - 16.0) + g[1] * (yy - 16.0)
        z = np.where(inside, top, 0.0) + rng.normal(0.0, 0.02, xx.shape)
        hm = HeightMap(z.astype(np.float32), float(xx[0, 0]), float(yy[0, 0]), PITCH)
        (region,) = segment(hm)
        m = measure(hm, region)
        true_max = 10.0 + g @ (corners[2] - 16.0)
        true_min = 10.0 + g @ (corners[0] - 16.0)
        assert m["top_model"] == "plane"
        assert m["max_height_mm"] == pytest.approx(true_max, abs=0.035)
        assert m["top_range_mm"] == pytest.approx(true_max - true_min, abs=0.05)

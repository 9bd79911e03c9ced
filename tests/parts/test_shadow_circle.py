"""A round top's end in laser shadow (parts.rim.shadow_circle): the circle its seen sides draw, placed by the samples.

An analytic scene, no renderer: a cylinder whose top falls by 34 deg towards the laser's shadow, swept by a sheet
y - s z = e_k frame after frame. The map is what the step split leaves: the top exact where the profiles saw it,
and, in each column of the shadow side, the plane carried half way from the last sample on the top to where the
next frame's sheet met the plane (up to ~1.3 mm past the rim: issue 10's seeds 2 and 10).
"""

import math

import numpy as np
import pytest

from stripeline.edge.laser.scan import HeightMap
from stripeline.edge.parts.measure import measure
from stripeline.edge.parts.rim import shadow_circle
from stripeline.edge.parts.segment import Region

PITCH = 0.2
S = -0.84  # sheet_s: dy/dz along the sheet; negative: the light falls towards +y, the shadow is there
CX, CY, R, H = 20.05, 20.03, 10.0, 30.0
TILT, AZ = 34.0, 262.0  # steepest ascent towards -y (a little -x): the low end lies in the shadow


def _gradient():
    t = math.tan(math.radians(TILT))
    return t * math.cos(math.radians(AZ)), t * math.sin(math.radians(AZ))


def plane(x, y):
    gx, gy = _gradient()
    return H + gx * (x - CX) + gy * (y - CY)


def _scene(shape: str, phase: float):
    """(height map, region, profiles) of a disc (or a square of side 2R) top swept at 1.1 mm of belt a frame."""
    gx, gy = _gradient()
    xs = np.arange(150) * PITCH
    ys = np.arange(150) * PITCH
    inside = ((lambda x, y: (x - CX) ** 2 + (y - CY) ** 2 <= R * R) if shape == "disc"
              else (lambda x, y: (np.abs(x - CX) <= R) & (np.abs(y - CY) <= R)))
    # frame k's sheet meets the top plane at y = (e_k + s (A + gy... )) in each column: y - s P(x, y) = e_k
    es = np.arange(-40.0, 60.0, 1.1) + phase
    rows_y, rows_z = [], []
    for e in es:
        a = H + gx * (xs - CX) - gy * CY  # P(x, y) = a + gy y
        y_top = (e + S * a) / (1.0 - S * gy)
        on = inside(xs, y_top)
        rows_y.append(np.where(on, y_top, e))  # else the belt (its z below the rim height: never a top sample)
        rows_z.append(np.where(on, plane(xs, y_top), 0.0))
    rows_y, rows_z = np.array(rows_y), np.array(rows_z)
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    z = np.where(inside(xx, yy), plane(xx, yy), 0.0)
    # the shadow side as the map's step split leaves it: per column, the plane up to half way between the last top
    # sample and the next frame's sheet on the plane, the belt beyond
    for j, x in enumerate(xs):
        top = np.flatnonzero(rows_z[:, j] > 1.0)
        if not len(top):
            continue
        k = top[-1]
        a = H + gx * (x - CX) - gy * CY
        y_next = (es[k + 1] + S * a) / (1.0 - S * gy)
        split = 0.5 * (rows_y[k, j] + y_next)
        beyond = ys > rows_y[k, j]
        z[beyond, j] = np.where(ys[beyond] <= split, plane(x, ys[beyond]), 0.0)
    hm = HeightMap(z=z.astype(np.float32), x0=0.0, y0=0.0, pitch=(PITCH, PITCH))
    region = Region(slice(0, 150), slice(0, 150), z > 0.25)
    return hm, region, (np.arange(len(es)), rows_y, rows_z)


def test_the_circle_the_sides_draw_places_a_round_top_s_low_end():
    """Over a frame's phases: within 0.1 mm of the true range (the outermost cell on the plane: up to +0.3 mm)."""
    true_range = 2 * R * math.tan(math.radians(TILT))
    with_rule, without = [], []
    for phase in np.arange(0.0, 1.1, 0.1):
        hm, region, profiles = _scene("disc", phase)
        with_rule.append(measure(hm, region, profiles=profiles, sheet_s=S)["top_range_mm"] - true_range)
        without.append(measure(hm, region)["top_range_mm"] - true_range)  # no profiles: the rule cannot act
    assert max(abs(e) for e in with_rule) <= 0.1
    # the split carried the outline past the rim: the outermost cell read the range long (what the rule fixes)
    assert max(without) > 0.25


def test_the_circle_is_found_where_it_is_and_not_on_a_square():
    hm, region, profiles = _scene("disc", 0.35)
    xs, ys = hm.xs, hm.ys
    found = shadow_circle(plane, region.cols, xs, ys, region.mask, profiles, sheet_s=S, tolerance_mm=0.05,
                          edge_mm=0.25, pitch=hm.pitch)
    assert found is not None
    cx, cy, r = found
    assert abs(cx - CX) <= 0.1 and abs(r - R) <= 0.1
    assert cy + r <= CY + R + 0.05  # the samples lie inside: the circle no further out than the rim
    assert abs((cy + r) - (CY + R)) <= 0.2

    square, s_region, s_profiles = _scene("square", 0.35)
    assert shadow_circle(plane, s_region.cols, square.xs, square.ys, s_region.mask, s_profiles, sheet_s=S,
                         tolerance_mm=0.05, edge_mm=0.25, pitch=square.pitch) is None


def test_a_square_top_keeps_the_outermost_cell():
    """No circle, no change: a box's top end in shadow is measured as before (its corners: rim.corner)."""
    hm, region, profiles = _scene("square", 0.0)
    assert measure(hm, region, profiles=profiles, sheet_s=S)["top_range_mm"] == measure(hm, region)["top_range_mm"]

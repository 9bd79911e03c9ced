"""A curved top's far flank past the terminator (parts.flank): carried over to its foot, never past its wall.

The scans come from the independent envelope renderer (sim.envelope: its own ray tracing, lens and encoder);
the truth is its closed form (footprint above the recipe's 0.25 mm rim, volume over it).
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.learn.classifier import build_classifier
from scipy import ndimage

from stripeline.edge.parts.flank import dilate3, fit_sphere, gradient_at, rim_circle, sphere_height, unseen
from stripeline.edge.parts.inspect import inspect_frames
from stripeline.edge.parts.measure import measure
from stripeline.edge.parts.recipe import Recipe
from stripeline.sim.envelope import random_scene, render_scan
from stripeline.sim.envelope.compare import PipelineResult, compare_parts
from stripeline.sim.envelope.scene import EnvelopePart


def test_sphere_fit_and_rim_circle_recover_known_shapes_through_noise_and_outliers():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-8, 8, 600), rng.uniform(-8, 8, 600)
    sphere = (1.5, -2.0, -6.0, 15.0)
    z = sphere_height(sphere, x, y) + rng.normal(0, 0.05, 600)
    z[:20] += 3.0  # stray cells
    (cx, cy, cz, r), inliers, rms = fit_sphere(x, y, z)
    assert (cx, cy, cz, r) == pytest.approx(sphere, abs=0.15)
    assert 0.9 < inliers < 0.99 and rms < 0.07
    # the seen rim's circle about the sphere's axis: a disc of radius 12 with a one-cell halo along its lit side
    # and its far side hidden; the halo does not pull it, the hidden side does not count
    pitch = 0.2
    g = (np.arange(160) - 80) * pitch
    xx, yy = np.meshgrid(g, g)
    r = np.hypot(xx - 1.0, yy + 0.5)
    mask = r <= 12.0
    mask |= (r <= 12.0 + pitch) & (yy < -8.0)
    hidden = (r > 12.0) & (r < 15.0) & (yy > 6.0)
    cx, cy, radius = rim_circle(mask, hidden, xx, yy, (1.0, -0.5), pitch_mm=pitch)
    assert (cx, cy) == (1.0, -0.5) and abs(radius - 12.0) < 0.5 * pitch
    assert rim_circle(np.abs(xx) + np.abs(yy) < 10.0, np.zeros_like(mask), xx, yy, (0.0, 0.0), pitch_mm=pitch) is None


def test_the_fast_neighbourhood_helpers_equal_ndimage_and_numpy_to_the_bit():
    rng = np.random.default_rng(7)
    ring = np.ones((3, 3), bool)
    for shape, share in (((40, 57), 0.1), ((3, 9), 0.5), ((25, 2), 0.9), ((1, 6), 0.5)):
        a = rng.random(shape) < share
        assert np.array_equal(dilate3(a), ndimage.binary_dilation(a, structure=ring))
        # an erosion with the box's outside counting as set (border 1) or not (border 0)
        assert np.array_equal(~dilate3(~a), ndimage.binary_erosion(a, structure=ring, border_value=1))
        assert np.array_equal(~dilate3(~a, border=True), ndimage.binary_erosion(a, structure=ring))
        if min(shape) >= 2:
            f = rng.normal(0, 3, shape)
            gy, gx = np.gradient(f, 0.2)
            ry, rx = gradient_at(f, a, 0.2)
            assert np.array_equal(ry, gy[a]) and np.array_equal(rx, gx[a])


def test_which_cells_were_unseen_does_not_depend_on_which_others_are_asked():
    # a box on a stripe scan: a 4 mm step whose shadow the sheet (y = Y + s z) leaves behind it in some columns
    rng = np.random.default_rng(11)
    pitch, s = 0.2, 0.8
    ys = 10.0 + np.arange(80) * pitch
    n_cols = 30
    rows_y, rows_z = [], []
    for k in range(60):
        y = 5.0 + 0.31 * k + rng.normal(0, 0.01, n_cols)
        on = (y > 14.0) & (y < 20.0) & (np.arange(n_cols) > 8)
        zk = np.where(on, 4.0, 0.0)
        yk = np.where(on, y + s * zk, y)
        yk[rng.random(n_cols) < 0.05] = np.nan  # dropped samples
        rows_y.append(np.r_[np.full(3, np.nan), yk])
        rows_z.append(np.r_[np.full(3, np.nan), zk])
    profiles = (None, rows_y, rows_z)
    z = np.zeros((len(ys), n_cols))
    z[rng.random(z.shape) < 0.03] = np.nan
    kw = dict(edge_mm=0.25, pitch_y=pitch, sheet_s=s)
    hidden, shadow, ceiling = unseen(z, ys, slice(3, 3 + n_cols), profiles, **kw)
    assert shadow.sum() > 50 and np.isfinite(ceiling).sum() > 1000  # the test can fail: a shadow is there
    where = rng.random(z.shape) < 0.3
    h2, s2, c2 = unseen(z, ys, slice(3, 3 + n_cols), profiles, where=where, **kw)
    assert np.array_equal(s2, shadow & where) and np.array_equal(c2[where], ceiling[where])
    assert np.array_equal(h2, ~np.isfinite(z) | (shadow & where)) and np.isinf(c2[~where]).all()


def _scene(parts):
    """Seed 21's rig and belt (27 mm/s at 89 fps), with the given parts and the scan to cover them."""
    scene = random_scene(21)
    tallest = max(p.truth([("x", -math.inf, math.inf)])["max_height_mm"] for p in parts)
    y0 = min(p.bounds()[2] for p in parts)
    y1 = max(p.bounds()[3] for p in parts)
    return dataclasses.replace(scene, parts=parts, start_mm=y0 - 4.0,
                               end_mm=y1 + tallest * math.tan(math.radians(scene.sheet_deg)) + 4.0)


@pytest.fixture(scope="module")
def cap_and_dome():
    """A steep cap (its flank past the light's reach) beside a dome on a tall wall (its cap steeper than the
    sheet at the wall's top: a sphere there stands under the light beyond the wall), through the functions
    replay calls."""
    cap = EnvelopePart("cap", x_mm=-30.0, y_mm=36.0, radius_mm=14.0, height_mm=10.0, albedo=0.1)
    dome = EnvelopePart("dome", x_mm=22.0, y_mm=40.0, radius_mm=20.0, height_mm=18.0, cap_mm=9.0, albedo=0.12)
    scan = render_scan(_scene([cap, dome]))
    calibration = Calibration.from_dict(json.loads(json.dumps(scan.calibration)), source="envelope calibration")
    recipe = Recipe.default()
    frames = ((frame, encoder) for frame, (_, encoder) in zip(scan.frames, scan.records))
    out = inspect_frames(frames, calibration, recipe, build_classifier(recipe))
    hm = out.heightmap
    result = PipelineResult([p.record for p in out.parts], hm.z, hm.xs, hm.ys, float(hm.pitch[0]))
    return scan, out, compare_parts(scan.truth, result)


def test_a_caps_unseen_flank_is_carried_to_its_foot_and_a_domes_not_past_its_wall(cap_and_dome):
    scan, out, rows = cap_and_dome
    assert sorted(r["kind"] for r in rows) == ["cap", "dome"] and len(out.parts) == 2
    for row in rows:
        e = row["errors"]
        assert abs(e["footprint_mm2"]) <= 0.03, (row["kind"], e)
        assert abs(e["volume_mm3"]) <= 0.03, (row["kind"], e)
        assert abs(e["max_height_mm"]) <= 0.15, (row["kind"], e)
    by_kind = {}
    for part in out.parts:
        row = min(rows, key=lambda r: math.dist(r["truth"]["centroid_mm"], part.record["centroid_mm"]))
        by_kind[row["kind"]] = (part, row)
    part, row = by_kind["cap"]
    # the cap's far flank lies in the laser's shadow: the footprint says how much of it is extrapolated, with an
    # uncertainty smaller than that share
    assert part.fit["flank_area_mm2"] > 0.03 * row["truth"]["footprint_mm2"]
    assert 0 < part.fit["flank_area_sd_mm2"] < part.fit["flank_area_mm2"]
    dome, _ = by_kind["dome"]
    assert dome.fit["flank_area_mm2"] > 0  # its shadowed flank too, bounded by the wall the rest of its rim draws
    # without the profiles (which cells were seen, where the light passed) the flank is left out: the test can fail
    bare = measure(out.heightmap, part.region)
    assert bare["flank_area_mm2"] == 0.0
    assert bare["footprint_mm2"] < (1 - 0.03) * row["truth"]["footprint_mm2"]

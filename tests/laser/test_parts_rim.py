"""A planar top's rim on the wall that faces the light (parts.rim): the plane at the wall's y, not at the map's outline."""

import json

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.learn.classifier import build_classifier
from stripeline.edge.parts.inspect import inspect_frames
from stripeline.edge.parts.measure import measure
from stripeline.edge.parts.recipe import Recipe
from stripeline.edge.parts.rim import wall_points
from stripeline.sim.envelope import random_scene, render_scan
from stripeline.sim.envelope.compare import PipelineResult, compare_parts


def test_wall_points_take_a_lit_walls_run_and_leave_a_side_walls_spread():
    rng = np.random.default_rng(5)
    pitch = 0.2
    xs = np.arange(40) * pitch
    ys = np.arange(60) * pitch
    mask = np.zeros((60, 40), bool)
    mask[10:50, 5:35] = True  # a box footprint, its near wall at y = 2.0 mm (row 10)

    def plane(x, y):
        return 10.0 + 0.0 * x + 0.0 * y

    rows_y, rows_z = [], []
    for k in range(30):  # frames climbing the near wall: one y, heights rising, a little noise in y
        y = np.full(40, np.nan)
        z = np.full(40, np.nan)
        y[5:35] = 1.97 + rng.normal(0, 0.02, 30)
        z[5:35] = 0.5 + 0.3 * k
        # column 20 is a side wall: its samples spread along y at mid height
        y[20], z[20] = 2.0 + 0.25 * k, 5.0
        rows_y.append(y)
        rows_z.append(z)
    wx, wy = wall_points(plane, slice(0, 40), xs, ys, mask, (np.arange(30), rows_y, rows_z), edge_mm=0.25,
                         below_mm=0.3)
    assert len(wx) >= 25 and not np.any(np.isclose(wx, xs[20]))
    assert np.all(np.abs(wy - 1.97) < 0.03)
    # no profiles: nothing
    assert len(wall_points(plane, slice(0, 40), xs, ys, mask, None, edge_mm=0.25, below_mm=0.3)[0]) == 0


@pytest.fixture(scope="module")
def steep_top_facing_the_light():
    """Envelope seed 10: a cylinder r 11.2 mm, top tilted 34 deg rising towards the light, 30 mm/s +-30 % at 83 fps;
    the first profile on the top lands up to a frame's sweep past the lit wall."""
    scan = render_scan(random_scene(10))
    calibration = Calibration.from_dict(json.loads(json.dumps(scan.calibration)), source="envelope calibration")
    recipe = Recipe.default()
    frames = ((frame, encoder) for frame, (_, encoder) in zip(scan.frames, scan.records))
    out = inspect_frames(frames, calibration, recipe, build_classifier(recipe))
    hm = out.heightmap
    rows = compare_parts(scan.truth, PipelineResult([p.record for p in out.parts], hm.z, hm.xs, hm.ys, float(hm.pitch[0])))
    return scan, out, rows


def test_a_steep_tops_max_height_is_read_at_its_lit_wall(steep_top_facing_the_light):
    scan, out, [row] = steep_top_facing_the_light
    [part] = out.parts
    assert part.fit["top_model"] == "plane"
    err = row["errors"]["max_height_mm"]
    assert abs(err) <= 0.1, err
    assert 0 < part.fit["max_height_sd_mm"] < 0.1
    # the map's outline alone (no profiles) stops short of the rim: the test can fail
    bare = measure(out.heightmap, part.region)
    assert bare["max_height_mm"] - row["truth"]["max_height_mm"] < -0.15

"""laser/occlusion.py: cells at a camera shadow's edge, against an analytic box, camera and sheet (issue 10's cells above)."""

import math

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.laser import occlusion
from stripeline.edge.laser.scan import ScanBuilder, ScanParams

PITCH = 0.2
CAMERA = np.array([0.0, -20.0, 360.0])  # a fixed camera (map frame), looking down from beside the box's -y side
BOX = (20.0, 30.0, -5.0, 5.0, 12.0)     # x0, x1, y0, y1, height: beside the camera's axis, so it hides the belt at +x


def grid():
    xs = np.arange(0.0, 50.0, PITCH)
    ys = np.arange(-15.0, 15.0, PITCH)
    x0, x1, y0, y1, h = BOX
    z = np.zeros((len(ys), len(xs)))
    inside = ((xs[None, :] >= x0) & (xs[None, :] <= x1)) & ((ys[:, None] >= y0) & (ys[:, None] <= y1))
    z[inside] = h
    return xs, ys, z


def view(x, y, z):
    return CAMERA[0] - x, CAMERA[1] - y, CAMERA[2] - z


def blocked_by_box(x, y, z):
    """Exact: whether the segment from (x, y, z) to the camera passes through the box (slab test)."""
    x0, x1, y0, y1, h = BOX
    p = np.array([x, y, z], float)
    d = CAMERA - p
    lo, hi = np.array([x0, y0, 0.0]), np.array([x1, y1, h])
    t0, t1 = 1e-9, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-12:
            if not lo[k] <= p[k] <= hi[k]:
                return False
            continue
        a, b = sorted(((lo[k] - p[k]) / d[k], (hi[k] - p[k]) / d[k]))
        t0, t1 = max(t0, a), min(t1, b)
    return t0 < t1


def test_the_belt_the_box_hides_from_the_camera_is_found():
    xs, ys, z = grid()
    hidden = occlusion.hidden_from_camera(z, xs, ys, view, margin_mm=0.1)
    truth = np.array([[blocked_by_box(x, y, z[i, j]) for j, x in enumerate(xs)] for i, y in enumerate(ys)])
    assert truth.sum() > 200  # the box does hide a strip of belt beyond it (12 mm x 30/360 ~ 1 mm wide)
    # the same cells, but for the shadow's rim (a cell's centre against the ray through the nearest cells)
    rim = np.zeros_like(truth)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            rim |= np.roll(np.roll(truth, di, 0), dj, 1) != truth
    assert np.array_equal(hidden[~rim], truth[~rim])
    # every hidden cell lies on the belt beyond the box from the camera (larger x, or larger y)
    i, j = np.nonzero(hidden)
    assert np.all(z[i, j] == 0.0) and np.all((xs[j] > BOX[1]) | (ys[i] > BOX[3]))


def test_a_tilted_top_and_a_dome_hide_nothing_of_themselves():
    xs = np.arange(0.0, 50.0, PITCH)
    ys = np.arange(-15.0, 15.0, PITCH)
    for slope_deg in (0.0, 20.0, 35.0):
        # a plane tilted towards and away from the camera (no cell of a plane can hide another from a camera above it)
        for sign in (1.0, -1.0):
            z = 20.0 + sign * math.tan(math.radians(slope_deg)) * (xs[None, :] - 25.0) + 0.0 * ys[:, None]
            assert not occlusion.hidden_from_camera(z, xs, ys, view, margin_mm=0.1).any(), (slope_deg, sign)
    r = np.hypot(xs[None, :] - 25.0, ys[:, None])
    dome = np.where(r < 14.0, np.sqrt(np.maximum(20.0 ** 2 - r ** 2, 0.0)) - math.sqrt(20.0 ** 2 - 14.0 ** 2), 0.0)
    hidden = occlusion.hidden_from_camera(dome, xs, ys, view, margin_mm=0.1)
    # the dome's own cap sees the camera; only belt beyond its rim (its walls leaning ~44 deg) may be hidden
    assert not hidden[dome > 0.0].any()


SHEET_S = -math.tan(math.radians(40.0))  # the sheet y = Y + s z, 40 deg to the vertical


def cut_stripe_map():
    """The box's map with a belt cell two cells along y from the hidden strip read 1 mm high: the stripe the box
    cut, its centre at the sheet's edge (under band / |s| = 1.0 mm, the most a 0.84 mm band can lift it)."""
    xs, ys, z = grid()
    hidden = occlusion.hidden_from_camera(z, xs, ys, view, margin_mm=0.1)
    i, j = np.nonzero(hidden)
    k = np.flatnonzero((i + 2 < len(ys)) & ~hidden[np.minimum(i + 2, len(ys) - 1), j])[0]
    cut = (i[k] + 2, j[k])
    z[cut] = 1.0
    return xs, ys, z, hidden, cut


def test_the_cut_stripe_beside_the_hidden_belt_is_dropped_not_the_box_nor_the_far_belt():
    """It and the belt within the band along y of hidden cells go; the box's top (a step up) and the rest stay."""
    xs, ys, z, hidden, cut = cut_stripe_map()
    band = 0.84
    drop = occlusion.shadow_edge(z, xs, ys, view, band_mm=band, sheet_s=SHEET_S, margin_mm=0.1)
    assert drop[cut]
    assert drop[hidden].all()
    assert not drop[z == BOX[4]].any()  # the top's cells beside the hidden belt: beyond a step, not in the band
    # nothing dropped further than the band along y from a hidden cell of its column
    i, j = np.nonzero(hidden)
    rows = np.arange(len(ys))
    dist = np.full(z.shape, np.inf)
    for c in np.unique(j):
        dist[:, c] = np.min(np.abs(rows[:, None] - i[j == c][None, :]), axis=1) * PITCH
    assert np.all(dist[drop] <= band + 1e-9)
    # and every seen cell within it on the belt is dropped (the band's whole reach)
    assert drop[(dist <= band - 1e-9) & (z < 3.0)].all()
    # a band that could not lift a stripe that high (the sheet nearly vertical: |s| large) leaves the cell
    steep = occlusion.shadow_edge(z, xs, ys, view, band_mm=band, sheet_s=-5.0, margin_mm=0.1)
    assert not steep[cut] and steep[hidden].all()


def test_a_hidden_strip_the_map_left_unseen_still_marks_its_edge():
    xs, ys, z, hidden, cut = cut_stripe_map()
    z[hidden] = np.nan  # the map did not fill the shadow
    drop = occlusion.shadow_edge(z, xs, ys, view, band_mm=0.84, sheet_s=SHEET_S, margin_mm=0.1)
    assert drop[cut] and not drop[~np.isfinite(z)].any()
    assert not drop[z == BOX[4]].any()


def test_no_occluder_no_drop_and_nan_is_unseen():
    xs, ys, z = grid()
    flat = np.zeros_like(z)
    assert not occlusion.shadow_edge(flat, xs, ys, view, band_mm=0.8, sheet_s=SHEET_S, margin_mm=0.1).any()
    z[:, : len(xs) // 2] = np.nan  # the box's half unseen: it hides nothing it is not known to be
    drop = occlusion.shadow_edge(z, xs, ys, view, band_mm=0.8, sheet_s=SHEET_S, margin_mm=0.1)
    assert not drop[~np.isfinite(z)].any()


def test_the_band_is_the_peak_windows_reach_on_the_belt():
    """half_window rows of a stripe on the belt: each row's ray meets the belt ~ a pixel's footprint further."""
    from stripeline.sim.laser_scene import paper_calibration

    for mm_per_px in (0.21, 0.1):
        b = ScanBuilder(Calibration.from_dict(paper_calibration(mm_per_px=mm_per_px)))
        band = occlusion.window_band_mm(b.triangulator, 4)
        assert band == pytest.approx(4 * mm_per_px, rel=0.05)


def test_the_rule_only_ever_drops_cells_beside_parts(paper_scan):
    """Through ScanBuilder on the paper rig's scan: the map with the rule is the map without it less some cells
    (NaN), all of them beside a part (the belt it hides and the band along it), none out on the open belt."""
    import copy
    from dataclasses import replace

    from scipy import ndimage

    _, _, builder, on, _, _ = paper_scan
    off_builder = copy.copy(builder)  # the same profiles, the rule off
    off_builder.params = replace(builder.params, camera_shadow_edges=False)
    off = off_builder.heightmap()
    assert builder.params.camera_shadow_edges and on.z.shape == off.z.shape
    same = np.isfinite(on.z)
    assert np.array_equal(on.z[same], off.z[same])
    dropped = np.isfinite(off.z) & ~same
    assert 0 < dropped.sum() < 0.02 * np.isfinite(off.z).sum()
    # beside a part: within the reach of a camera ray past a cell 3 mm up (3 x 80 / 360 mm) and the band
    near = ndimage.maximum_filter(np.where(np.isfinite(off.z), off.z, 0.0), size=2 * int(3.0 / on.pitch[0]) + 1)
    assert np.all(near[dropped] > 1.0)



@pytest.mark.parametrize("d", [1, 2, 3])
def test_growing_a_square_maximum_is_scipys_maximum_filter(d):
    """_grow (three shifted copies an axis, the cheap way) against ndimage's filter, unseen (-inf) cells and edges."""
    from scipy import ndimage

    rng = np.random.default_rng(d)
    a = rng.normal(size=(37, 23))
    a[rng.random(a.shape) < 0.3] = -np.inf
    h = 2  # squares of half-width 2 first (as the rings hold), then d wider each way (d <= h + 1)
    square = ndimage.maximum_filter(a, size=2 * h + 1, mode="constant", cval=-np.inf)
    want = ndimage.maximum_filter(a, size=2 * (h + d) + 1, mode="constant", cval=-np.inf)
    assert np.array_equal(occlusion._grow(square, d), want)
    assert np.array_equal(occlusion._grow(a, 1), ndimage.maximum_filter(a, size=3, mode="constant", cval=-np.inf))


def test_no_occluder_beyond_the_reach_bound_hides_a_cell():
    """reach_columns bounds how far aside (map columns) an occluder can stand and still hide a cell of a box: a wall
    as tall as allowed just beyond the bound, between the box and the camera, hides nothing of it; at the bound's
    edge and nearer it hides the belt behind it."""
    camera = np.array([-40.0, 0.0, 80.0])  # low and to the side: lines of sight run towards -x, rising ~2 a mm

    def side_view(x, y, z):
        return camera[0] - x, camera[1] - y, camera[2] - z

    xs = np.arange(0.0, 40.0, PITCH)
    ys = np.arange(-5.0, 5.0, PITCH)
    cols = (100, 150)        # the box of cells asked about: x 20..29.8, the whole y range, belt level
    height = 6.0
    near = occlusion.reach_columns(side_view, xs[[cols[0], cols[1] - 1]], ys[[0, -1]], 0.0, height, margin_mm=0.1,
                                   pitch=PITCH)
    assert near is not None and 1 <= near < cols[0]

    def hidden_with_wall_at(column):
        z = np.zeros((len(ys), len(xs)))
        z[:, column] = height   # a wall along y, one column wide, on the camera's side of the box
        return occlusion.hidden_from_camera(z, xs, ys, side_view, margin_mm=0.1)[:, cols[0]:cols[1]]

    assert not hidden_with_wall_at(cols[0] - near - 1).any()
    assert hidden_with_wall_at(cols[0] - 2).any()

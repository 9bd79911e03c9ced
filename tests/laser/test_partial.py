"""laser/partial: a rim sample lit by part of the sheet's thickness, moved along its camera ray onto its surface.

The oracle is the scene's own geometry, written here: a planar top, a sheet of known travel and tilt, a camera
point; the lit point on the top is where the part of the sheet still on the top meets it, and the sample the
triangulator makes of it is where the camera's ray through that point meets the sheet's centre plane.
"""

import numpy as np
import pytest

from stripeline.edge.laser.partial import onto_surface, ray_onto_line, rim_candidates, rim_splits, shadowed_side

S = -0.84  # sheet: y = travel + S z (40 deg from vertical, leaning back as on the envelope's rig)
CAMERA = np.array([-25.0, 360.0])  # (y, z) of the camera at travel 0; it moves with the sheet
NOISE = 0.11


def top(y, *, h=20.0, m=-0.3):
    return h + m * y


def triangulated(lit_y, lit_z, travel):
    """Where the camera's ray through a lit point meets the sheet's centre plane at this travel (the oracle)."""
    cy, cz = CAMERA[0] + travel, CAMERA[1]
    # the ray p = lit + t (camera - lit); on the plane: p_y - S p_z = travel
    dy, dz = cy - lit_y, cz - lit_z
    t = (travel - (lit_y - S * lit_z)) / (dy - S * dz)
    return lit_y + t * dy, lit_z + t * dz


def view(y, z):
    """Towards the camera from a sample (the camera's travel is the sample's sheet's)."""
    travel = np.asarray(y) - S * np.asarray(z)
    return CAMERA[0] + travel - y, CAMERA[1] - z


def on_top_at_travel(travel, *, h=20.0, m=-0.3):
    """Where the sheet's centre plane at this travel meets the top: (y, z)."""
    y = (travel + S * h) / (1.0 - S * m)
    return y, top(y, h=h, m=m)


def column(lit_offset_travel, *, trailing=True, h=20.0, m=-0.3, rim_travel=10.0):
    """One column's samples sorted by y: five full-sheet top samples (their sheets a whole thickness and more from
    the rim's), the partial-sheet one, the belt beyond (trailing) or before (leading). lit_offset_travel: the lit
    point's travel from its sheet's centre plane."""
    d = -1.0 if trailing else 1.0
    ys, zs = [], []
    for i in range(5):
        y, z = on_top_at_travel(rim_travel + d * (2.1 + 1.0 * i), h=h, m=m)
        ys.append(y)
        zs.append(z)
    # the partial sheet: it lights the top where travel + offset meets it; the triangulator puts that point on
    # the centre plane (rim_travel)
    lit_y, lit_z = on_top_at_travel(rim_travel + lit_offset_travel, h=h, m=m)
    sy, sz = triangulated(lit_y, lit_z, rim_travel)
    ys.append(sy)
    zs.append(sz)
    ys.append(sy + (0.6 if trailing else -0.6))  # the belt beyond the rim
    zs.append(0.0)
    order = np.argsort(ys)
    y, z = np.array(ys)[order], np.array(zs)[order]
    joined = np.ones(len(y) - 1, dtype=bool)
    joined[int(np.flatnonzero(np.abs(np.diff(z)) > 5)[0])] = False
    k = int(np.flatnonzero(order == 5)[0])
    return y, z, joined, k, (lit_y, lit_z)


def moved_column(y, z, joined, *, half=1.0, sides=(-1, 1)):
    g = np.zeros(len(y))
    rims = rim_candidates(g, y, z, joined, noise_z=NOISE, sheet_s=S, max_travel_mm=half, sides=sides)
    vy, vz = view(y[rims.sample], z[rims.sample])
    y2, z2, moved = onto_surface(y, z, vy, vz, rims, sheet_s=S, max_travel_mm=half, noise_z=NOISE)
    out = np.zeros(len(y), dtype=bool)
    out[rims.sample[moved]] = True
    side = np.zeros(len(y), dtype=int)
    side[rims.sample] = rims.side
    return side, (y2, z2, out), rims


def test_ray_meets_line_where_the_algebra_says():
    # z = 10 - 0.5 y; ray from (2, 12) along (0.1, -1): 12 - t = 10 - 0.5 (2 + 0.1 t) -> t = 3 / 0.95
    y, z, t = ray_onto_line(2.0, 12.0, 0.1, -1.0, 0.0, 10.0, 4.0, 8.0)
    assert t == pytest.approx(3 / 0.95)
    assert (y, z) == pytest.approx((2.0 + 0.1 * t, 12.0 - t))
    assert z == pytest.approx(10.0 - 0.5 * y)
    # a ray along the line meets it nowhere in particular
    assert np.isnan(ray_onto_line(0.0, 10.0, 2.0, -1.0, 0.0, 10.0, 4.0, 8.0)[0])


@pytest.mark.parametrize("trailing, offset", [(True, -0.7), (True, -0.95), (False, 0.7), (False, 0.95)])
def test_partial_sheet_sample_lands_on_the_lit_point(trailing, offset):
    y, z, joined, k, (lit_y, lit_z) = column(offset, trailing=trailing)
    side, (y2, z2, moved), _ = moved_column(y, z, joined)
    assert side[k] == (-1 if trailing else 1)
    assert abs(z[k] - lit_z) > 0.3  # the triangulated sample is off the top (the case this is for)
    assert moved[k] and moved.sum() == 1
    assert y2[k] == pytest.approx(lit_y, abs=1e-9)
    assert z2[k] == pytest.approx(lit_z, abs=1e-9)
    others = np.arange(len(y)) != k
    assert np.array_equal(y2[others], y[others]) and np.array_equal(z2[others], z[others])


def test_the_step_lies_between_the_lit_point_and_the_sheets_plane_on_the_top():
    y, z, joined, k, (lit_y, _) = column(-0.8)
    _, (y2, z2, moved), rims = moved_column(y, z, joined)
    split = np.full(len(joined), np.inf)
    split[k] = 0.5 * (y[k] + y[k + 1])
    out = rim_splits(split, y2, z2, y, z, rims, moved[rims.sample], sheet_s=S)
    plane_y, _ = on_top_at_travel(10.0)  # where the sample's sheet's centre plane meets the top (the oracle's)
    assert lit_y < plane_y
    assert out[k] == pytest.approx(0.5 * (lit_y + plane_y), abs=1e-9)
    assert np.array_equal(np.delete(out, k), np.delete(split, k))


def test_beyond_a_sheets_half_thickness_or_on_the_wrong_side_it_stays():
    y, z, joined, k, _ = column(-0.9)
    _, (y2, z2, moved), _ = moved_column(y, z, joined, half=0.8)  # the sheet cannot reach that far
    assert not moved.any() and np.array_equal(z2, z) and np.array_equal(y2, y)
    # a trailing rim's sample that would have been lit from ahead of its sheet: not a partial sheet
    y, z, joined, k, _ = column(+0.6)
    side, (y2, z2, moved), _ = moved_column(y, z, joined)
    assert side[k] == -1 and not moved.any()


def test_a_sample_on_its_surface_within_noise_stays():
    y, z, joined, k, _ = column(-0.03)  # nearly a full sheet: on the top within the line's noise
    side, (y2, z2, moved), _ = moved_column(y, z, joined)
    assert side[k] == -1 and not moved.any()
    assert np.array_equal(y2, y) and np.array_equal(z2, z)


def test_only_the_shadowed_rim_when_asked():
    y, z, joined, k, _ = column(0.9, trailing=False)
    side, (_, _, moved), _ = moved_column(y, z, joined, sides=(shadowed_side(S),))
    assert not side.any() and not moved.any()


def test_a_surface_that_is_not_straight_is_no_reference():
    y, z, joined, k, _ = column(-0.9)
    z = z.copy()
    z[k - 3] += 0.3  # one of the surface's samples off its line by more than the noise
    side, (_, _, moved), _ = moved_column(y, z, joined)
    assert not side.any() and not moved.any()
    # nor one broken by a step between the rim and its surface
    y, z, joined, k, _ = column(-0.9)
    joined = joined.copy()
    joined[k - 2] = False
    side, _, _ = moved_column(y, z, joined)
    assert not side.any()


def test_a_short_top_and_columns_apart_give_no_rims():
    # a top of three samples between two steps: no surface beyond a sheet's thickness on it
    y = np.arange(6.0)
    z = np.array([0.0, 5.0, 5.0, 5.0, 0.0, 0.0])
    joined = np.array([False, True, True, False, True])
    rims = rim_candidates(np.zeros(6), y, z, joined, noise_z=NOISE, sheet_s=S, max_travel_mm=0.1)
    assert not rims.sample.size
    # a rim whose surface runs into the next column
    y, z, joined, k, _ = column(-0.9)
    g = np.zeros(len(y))
    g[: k - 3] = -1.0
    rims = rim_candidates(g, y, z, joined, noise_z=NOISE, sheet_s=S, max_travel_mm=1.0)
    assert not rims.sample.size


def test_a_curved_top_is_followed_as_its_line_allows():
    # a cylinder's flank along a column: the fitted line is its local chord; the moved sample is nearer the true
    # lit point than the triangulated one was
    r = 40.0

    def arc(yy):
        return np.sqrt(r * r - yy ** 2) - 20.0

    def meet(travel):  # where the centre plane at this travel meets the arc (fixed point)
        yy = 0.0
        for _ in range(100):
            yy = travel + S * arc(yy)
        return yy

    rim_travel = 5.0
    ys = [meet(rim_travel - 2.1 - 0.6 * i) for i in range(5)]
    ly = meet(rim_travel - 0.7)
    sy, sz = triangulated(ly, arc(ly), rim_travel)
    y = np.array(sorted(ys) + [sy, sy + 0.6])
    z = np.array([arc(v) for v in sorted(ys)] + [sz, 0.0])
    joined = np.array([True] * 5 + [False])
    side, (y2, z2, moved), _ = moved_column(y, z, joined, half=1.0)
    assert moved[5]
    assert abs(z2[5] - arc(ly)) < 0.25 * abs(z[5] - arc(ly))


# ---- through ScanBuilder (the paper rig's calibration, profiles placed on their sheets as the triangulator does) ----

@pytest.fixture(scope="module")
def paper():
    from stripeline.edge.calibration import Calibration
    from stripeline.sim.laser_scene import paper_calibration

    return Calibration.from_dict(paper_calibration())


def _scan(calibration, params, *, height=10.0, rim_y=39.7, lit_off=0.6):
    """A flat top (x -5..5) on the belt, its rim at rim_y on the side the sheet shadows (shadowed_side), swept by
    frames 1 mm apart. In the frame whose sheet's centre plane meets the top's height within 0.5 mm outside the
    rim, the sample is where the camera's ray through the lit point (on the top, `lit_off` mm of travel from that
    plane, towards the top) meets the plane: the oracle's geometry, not partial.py's."""
    from stripeline.edge.laser.scan import Profile, ScanBuilder

    b = ScanBuilder(calibration, params)
    d = shadowed_side(b.sheet_s)  # -1: the top lies before the rim (y < rim_y); +1: after it
    x = b.grid_x
    part = np.abs(x) <= 5.0
    n = b._sheet_n
    for frame, travel in enumerate(np.arange(0.0, 80.0, 1.0)):
        foot = b._sheet_y0(x) + travel  # y where this sheet meets the belt, per column
        y_top = foot + b.sheet_s * height  # where its centre plane meets the top's height
        outside = d * (rim_y - y_top)  # > 0: past the rim, off the top
        z = np.where(part & (outside <= 0), height, 0.0)
        y = foot + b.sheet_s * z
        partial_col = part & (outside > 0) & (outside < 0.5)
        if partial_col.any():
            lx = x[partial_col]
            ly = y_top[partial_col] + d * lit_off  # on the top, the sheet's part still on it
            cam = b._camera0 + np.array([0.0, travel, 0.0])
            ray = np.stack([cam[0] - lx, cam[1] - ly, np.full(len(lx), cam[2] - height)])
            # the sheet at this travel, n.p = k + n_y travel, along the ray p = lit + t ray
            k = b._sheet_k + n[1] * travel
            t = (k - (n[0] * lx + n[1] * ly + n[2] * height)) / (n @ ray)
            z[partial_col] = height + t * ray[2]
            y[partial_col] = ly + t * ray[1]
        b._store(Profile(frame, x.copy(), y, z, np.ones(len(x))))
    return b, d


def test_scan_builder_takes_a_partial_sheet_sample_onto_its_lit_point(paper, monkeypatch):
    """The hook's wiring: ScanBuilder's camera rays and sheet (map frame) move the partial-sheet samples onto the
    oracle's lit points, and nothing else; off, the map is the map without the rule."""
    from stripeline.edge.laser import partial
    from stripeline.edge.laser.scan import ScanParams

    seen = []
    original = partial.onto_surface

    def spy(y, z, vy, vz, rims, **kw):
        out = original(y, z, vy, vz, rims, **kw)
        seen.append((y.copy(), z.copy(), out, rims))
        return out

    monkeypatch.setattr(partial, "onto_surface", spy)
    off, d = _scan(paper, ScanParams())
    a = off.heightmap()
    assert not seen  # off: the rule never runs
    on, _ = _scan(paper, ScanParams(partial_sheet_mm=1.0))
    b = on.heightmap()
    (y, z, (y2, z2, moved), rims), = seen
    k = rims.sample[moved]
    assert k.size >= 20  # the part's columns' rim samples (about 10 mm of rim at a 0.2-0.3 mm pitch)
    # the oracle's lit points: on the top (height 10), 0.6 mm of travel from the sample's centre plane
    assert np.allclose(z2[k], 10.0, atol=2e-3)
    assert np.all(np.abs(z[k] - 10.0) > 0.3)
    travel_before = y[k] - on.sheet_s * z[k]
    travel_after = y2[k] - on.sheet_s * z2[k]
    assert np.allclose(travel_after - travel_before, d * 0.6, atol=5e-3)
    # the map on the top stays the top, and away from the rim the map is the one without the rule
    cols = np.flatnonzero(np.abs(a.xs) <= 4.0)
    inside = (d * (a.ys - 39.7) > 0.3) & (d * (a.ys - 39.7) < 5.0)
    assert np.all(np.abs(b.z[np.ix_(inside, cols)] - 10.0) < 0.05)
    far = np.abs(a.ys - 39.7) > 3.0
    assert np.array_equal(a.z[far], b.z[far], equal_nan=True)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "1"])
def test_the_sheets_half_thickness_is_checked(paper, bad):
    from stripeline.edge.laser.scan import ScanBuilder, ScanParams

    with pytest.raises(ValueError, match="partial_sheet_mm"):
        ScanBuilder(paper, ScanParams(partial_sheet_mm=bad))

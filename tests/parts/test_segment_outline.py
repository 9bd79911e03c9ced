"""parts.segment: unseen cells the footprint brackets along a row or a column are the part's (seen belt never is); the
outline is continuous across columns (row_majority)."""

import numpy as np

from stripeline.edge.laser.scan import HeightMap
from stripeline.edge.parts.segment import Region, SegmentParams, bracketed_unseen, row_majority, segment

PITCH = 0.2
R, H = 8.0, 10.0  # the disc's radius and height (mm)


def _disc_map():
    """A flat disc of radius R, height H on a belt at 0, its centre at (0, 0); and the cell centres."""
    xs = np.arange(-12.0, 12.0 + 1e-9, PITCH)
    ys = np.arange(-12.0, 14.0 + 1e-9, PITCH)
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    inside = xx ** 2 + yy ** 2 <= R ** 2
    z = np.where(inside, H, 0.0).astype(np.float32)
    return z, xx, yy, inside


def _area(z, **params) -> float:
    hm = HeightMap(z, -12.0, -12.0, (PITCH, PITCH))
    regions = segment(hm, SegmentParams(**params))
    assert len(regions) == 1
    return float(regions[0].mask.sum()) * PITCH * PITCH


def test_bracketed_unseen_lines():
    m = np.array([[1, 0, 0, 1, 0],
                  [1, 0, 1, 0, 0],
                  [0, 0, 0, 0, 0]], bool)
    unseen = np.array([[0, 1, 1, 0, 1],
                       [0, 1, 0, 1, 1],
                       [1, 1, 1, 1, 1]], bool)
    # row 0: the two unseen cells between footprint cells join; the one past the last does not; row 1 likewise;
    # then along columns: column 1's unseen cells below row 1 have no footprint cell after them
    expected = np.array([[1, 1, 1, 1, 0],
                         [1, 1, 1, 0, 0],
                         [0, 0, 0, 0, 0]], bool)
    assert np.array_equal(bracketed_unseen(m, unseen), expected)
    # seen cells between footprint cells (belt seen) stay out
    assert np.array_equal(bracketed_unseen(m, np.zeros_like(m)), m)


def test_lost_stripes_reaching_the_rim_count_with_the_part():
    z, xx, yy, inside = _disc_map()
    true_area = float(inside.sum()) * PITCH * PITCH
    # a band of columns whose top stripes were lost from y = 3 on, to 2 mm past the disc's rim, belt seen beyond:
    # open to the belt (the 2-D fill cannot close it), bracketed along its rows by the top either side
    lost = (np.abs(xx) <= 0.5) & (yy >= 3.0) & (yy <= np.sqrt(np.clip(R ** 2 - xx ** 2, 0.0, None)) + 2.0)
    z[lost] = np.nan
    area = _area(z)
    assert abs(area - true_area) <= 0.01 * true_area
    # the unseen cells past the rim (belt either side of them along their rows, nothing after them along the
    # column) are not the part's
    past = lost & ~inside
    assert past.any()
    hm = HeightMap(z, -12.0, -12.0, (PITCH, PITCH))
    region = segment(hm)[0]
    full = np.zeros(z.shape, bool)
    full[region.rows, region.cols] = region.mask
    assert not (full & past).any()
    # every lost cell with the disc's top seen either side of the band along its row is the part's
    half_width = np.sqrt(np.clip(R ** 2 - yy ** 2, 0.0, None))
    bracketed = lost & inside & (half_width > 0.5 + PITCH)
    assert bracketed.sum() > 100
    assert (full & bracketed).sum() == bracketed.sum()
    # without the rule (the 2-D fill alone) the band is lost: the test can fail
    assert abs(area - true_area) < 0.5 * float(bracketed.sum()) * PITCH * PITCH


def test_a_seen_notch_stays_a_notch():
    z, xx, yy, inside = _disc_map()
    notch = (np.abs(xx) <= 0.5) & (yy >= 3.0) & inside
    z[notch] = 0.0  # belt seen in a slot from inside the disc out through its rim
    area = _area(z)
    expected = float((inside & ~notch).sum()) * PITCH * PITCH
    # the lattice's lone extreme cells (a disc's outermost row holds one cell) leave by row_majority: a cell or two
    assert abs(area - expected) <= 2 * PITCH * PITCH + 1e-9


def test_unseen_beside_the_part_stays_out():
    z, xx, yy, inside = _disc_map()
    shadow = ~inside & (xx > 0) & (np.abs(yy) <= 4.0)  # a laser shadow beside the disc, bracketed by nothing
    z[shadow] = np.nan
    true_area = float(inside.sum()) * PITCH * PITCH
    assert abs(_area(z) - true_area) <= 2 * PITCH * PITCH + 1e-9


def test_row_majority_cells():
    m = np.array([[0, 0, 0, 1, 0, 0, 0],
                  [0, 1, 1, 1, 1, 1, 0],
                  [0, 1, 1, 0, 1, 1, 0],
                  [0, 1, 1, 0, 1, 1, 0]], bool)
    seen = np.ones_like(m)
    low = ~m
    out = row_majority(m, seen, low)
    # row 0: the lone cell leaves (a column carried past both neighbours' rims); rows 2, 3: the belt-level cell
    # between two footprint cells joins (a column stopped short of both)
    assert not out[0].any()
    assert out[1:].tolist() == [[False, True, True, True, True, True, False]] * 3
    # a cell standing above the edge (another body's) never joins, an unseen cell never changes
    high = low.copy()
    high[2, 3] = False
    assert not row_majority(m, seen, high)[2, 3]
    unseen = seen.copy()
    unseen[0, 3] = False
    assert row_majority(m, unseen, low)[0, 3]


def _tilted_disc(*, carry_col=None, short_col=None):
    """A planar top z = H + 3 + 0.5 y (mm) over a disc of radius R; optionally one column's rim carried 1 mm past the
    true rim at its top's height (a half-way split overshooting), one stopped 1.5 mm short at the belt's level (a
    lost stripe). Returns the map and the true footprint, volume and top range (over the lattice's cells)."""
    z, xx, yy, inside = _disc_map()
    top = H + 3.0 + 0.5 * yy
    z = np.where(inside, top, 0.0)
    truth = (float(inside.sum()) * PITCH * PITCH, float(top[inside].sum()) * PITCH * PITCH,
             float(top[inside].max() - top[inside].min()))
    xs = xx[0]
    rim = np.sqrt(np.clip(R ** 2 - xx ** 2, 0.0, None))
    if carry_col is not None:
        carry = (xx == xs[carry_col]) & (yy > rim) & (yy <= rim + 1.0)
        assert carry.any()
        z[carry] = top[carry]
    if short_col is not None:
        short = (xx == xs[short_col]) & inside & (yy > rim - 1.5) & (yy > 0)
        assert short.any()
        z[short] = 0.0
    return z.astype(np.float32), truth


def _measured(z):
    from stripeline.edge.parts.measure import measure

    hm = HeightMap(z, -12.0, -12.0, (PITCH, PITCH))
    (region,) = segment(hm)
    patch = region.patch(hm)
    plain = Region(region.rows, region.cols, np.isfinite(patch) & (patch > 0.25))  # the map's outline as it stands
    return region, measure(hm, region), measure(hm, plain)


CENTRE = int(round(12.0 / PITCH))  # the disc's centre column


def test_a_column_stopped_short_takes_its_neighbours_height():
    z, (area, volume, _) = _tilted_disc(short_col=CENTRE - 3)
    region, m, m0 = _measured(z)
    assert region.carried is not None and region.carried.sum() >= 5
    # within the lattice's lone extreme cells (two cells) of the truth; the outline as it stands is 7 cells short
    assert abs(m["footprint_mm2"] - area) <= 2 * PITCH * PITCH + 1e-9
    assert abs(m["volume_mm3"] - volume) <= 2 * PITCH * PITCH * H
    assert area - m0["footprint_mm2"] >= 5 * PITCH * PITCH
    assert volume - m0["volume_mm3"] >= 5 * PITCH * PITCH * H


def test_a_column_carried_past_its_neighbours_rim_is_cut():
    z, (_, _, top_range) = _tilted_disc(carry_col=CENTRE + 2)
    region, m, m0 = _measured(z)
    # the top's range within a cell's slope (0.5 x 0.2 mm) of the truth; the carried column's 1 mm reads in the
    # outline as it stands
    assert abs(m["top_range_mm"] - top_range) <= 0.5 * PITCH + 1e-6
    assert m0["top_range_mm"] - top_range > 0.4

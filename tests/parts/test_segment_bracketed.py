"""parts.segment: unseen cells the footprint brackets along a row or a column are the part's; seen belt never is."""

import numpy as np

from stripeline.edge.laser.scan import HeightMap
from stripeline.edge.parts.segment import SegmentParams, bracketed_unseen, segment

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
    assert abs(area - expected) <= 1e-9


def test_unseen_beside_the_part_stays_out():
    z, xx, yy, inside = _disc_map()
    shadow = ~inside & (xx > 0) & (np.abs(yy) <= 4.0)  # a laser shadow beside the disc, bracketed by nothing
    z[shadow] = np.nan
    true_area = float(inside.sum()) * PITCH * PITCH
    assert abs(_area(z) - true_area) <= 1e-9

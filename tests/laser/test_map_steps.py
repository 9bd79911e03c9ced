"""Map building's step evidence (issue 10): the fan's leaning rays across a profile, a side seen by the frames
between two samples of a column, and what those frames saw there.

Synthetic profiles on the paper rig's calibration, placed on their sheets (y = Y + s z) exactly as the
triangulator places stripe points, so each rule is checked on the case it is for, with a control that
shows the case without the rule's evidence coming out the other way. The envelope scenes (test_envelope.py,
an independent renderer) check the rules together.
"""

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.laser import scan as scan_module
from stripeline.edge.laser.scan import Profile, ScanBuilder, ScanParams
from stripeline.sim.laser_scene import paper_calibration


@pytest.fixture(scope="module")
def builder_args():
    return Calibration.from_dict(paper_calibration())


def fresh(calibration) -> ScanBuilder:
    return ScanBuilder(calibration)


def add_profile(b: ScanBuilder, frame: int, z: np.ndarray, travel_mm: float) -> None:
    """One frame's profile on the x grid: heights z (NaN: no stripe), each point on that frame's sheet."""
    x = b.grid_x
    y = b._sheet_y0(x) + travel_mm + b.sheet_s * z
    b._store(Profile(frame, x.copy(), np.where(np.isfinite(z), y, np.nan), z.astype(np.float64),
                     np.where(np.isfinite(z), 1.0, 0.0)))


def test_the_fan_rule_is_the_least_angle_to_any_ray_it_may_have_sent(builder_args):
    """_to_fan's exact arc minimum against a dense sweep of the rays from the unleaning one to the most leaning."""
    b = fresh(builder_args)
    rng = np.random.default_rng(10)
    n = 4000
    x = rng.uniform(-70, 70, n)
    z = rng.uniform(0, 40, n)
    # chords of every kind, and many in the sheet's vertical (the ones a fan's lean decides)
    t = rng.normal(size=(n, 3))
    along = rng.random(n) < 0.5
    t[along] = np.stack([rng.normal(0, 0.2, along.sum()), np.full(along.sum(), b.sheet_s),
                         np.ones(along.sum())], axis=1)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    got = b._to_fan(t[:, 0], t[:, 1], t[:, 2], x, z)
    lean = -(x - b._camera0[0]) / np.maximum(scan_module.SOURCE_HEIGHT_SHARE * b._camera0[2] - z, 1.0)
    best = np.full(n, np.inf)
    for f in np.linspace(0.0, 1.0, 2001):
        r = np.stack([f * lean, np.full(n, b.sheet_s), np.ones(n)], axis=1)
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        best = np.minimum(best, np.linalg.norm(np.cross(t, r), axis=1))
    assert np.max(np.abs(got - best)) < 2e-3
    # the lean matters: for chords along the sheet, the least angle is often well below the unleaning ray's
    r0 = np.array([0.0, b.sheet_s, 1.0]) / np.hypot(b.sheet_s, 1.0)
    plain = np.linalg.norm(np.cross(t, r0), axis=1)
    assert np.mean(got[along] < plain[along] - 0.02) > 0.2


def test_a_chord_along_a_leaning_ray_is_a_step_across_the_profile(builder_args):
    """Belt to a 3 mm top across 4 columns at x = -50 mm: parallel to a ray the fan may have sent there (a shadow's
    edge, the light passing the rim to the belt beside it) is a step; the same chord near the camera's x, where
    no ray leans, is one surface, as it was before the fan's rays were taken in."""
    b = fresh(builder_args)
    height = 3.0
    for x_a, expect in ((-50.0, False), (0.0, True)):
        lean = -(x_a - b._camera0[0]) / (scan_module.SOURCE_HEIGHT_SHARE * b._camera0[2])
        dx = lean * height if x_a else 0.84  # along the most leaning ray, or 0.84 mm aside at the centre
        z_a, z_b = 0.0, height
        y_a = float(b._sheet_y0(x_a)) + 50.0
        y_b = float(b._sheet_y0(x_a + dx)) + 50.0 + b.sheet_s * height
        joined = b._joins_x(np.array([x_a]), np.array([y_a]), np.array([z_a]), np.array([x_a + dx]),
                            np.array([y_b]), np.array([z_b]))
        assert bool(joined[0]) is expect, (x_a, dx)


def _rim_scan(calibration, *, side_seen: bool) -> tuple[ScanBuilder, int]:
    """A column k at x ~ 0 where a top's edge crosses: belt in frames 0..2, top (5 mm) from frame 5 on; frames 3
    and 4 miss column k. side_seen: their profiles have the belt just left of k and the top just right (the
    edge crossing the column in those frames), else they miss the whole neighbourhood (plain dropouts)."""
    b = fresh(calibration)
    n = len(b.grid_x)
    k = int(np.argmin(np.abs(b.grid_x)))
    step_mm = 2.0  # the sheet's travel a frame: the column's belt-to-top chord faces light and camera
    for frame in range(9):
        z = np.zeros(n)
        z[k + 1:] = 5.0
        if frame >= 5:
            z[k] = 5.0
        if frame in (3, 4):
            z[k] = np.nan
            if not side_seen:
                z[k - 6:k + 7] = np.nan
        add_profile(b, frame, z, frame * step_mm)
    return b, k


def test_frames_that_saw_a_side_cross_a_column_make_its_samples_a_step(builder_args):
    """No ramp from the belt up to the top along column k when the frames between saw the edge cross it."""
    b, k = _rim_scan(builder_args, side_seen=True)
    # the column's two samples round the missed frames would be one surface by the chord rule alone
    y_belt = float(b._rows_y[2][k])
    y_top = float(b._rows_y[5][k])
    assert bool(b._joins_y(b.grid_x[k], y_belt, 0.0, y_top, 5.0))
    hm = b.heightmap(y_belt, y_top)
    col = hm.z[:, k]
    seen = np.isfinite(col)
    assert seen.sum() >= 5
    # a step: every cell either side's height (within noise), none on a ramp between
    between = seen & (col > 0.5) & (col < 4.5)
    assert not between.any(), np.round(col, 2).tolist()
    assert (col[seen] < 0.5).any() and (col[seen] > 4.5).any()


def test_plain_dropouts_between_two_samples_still_join(builder_args):
    """The control: the same column with the frames between seeing nothing round it is joined (dropped peaks
    on a surface) and ramps, so the side evidence is what made the step above."""
    b, k = _rim_scan(builder_args, side_seen=False)
    y_belt = float(b._rows_y[2][k])
    y_top = float(b._rows_y[5][k])
    col = b.heightmap(y_belt, y_top).z[:, k]
    assert np.any((col > 0.5) & (col < 4.5))


def _between_column(b: ScanBuilder, between_z, hole=None):
    """Column 0 of a toy map: samples A (frame 0, z 0) and B (frame 3, z 5) with one frame between (frame 1)
    that saw `between_z` in the column (NaN: nothing) or had a dropout with heights `hole` round it."""
    travel = np.array([0.0, 2.0, 4.0, 6.0])
    x = np.array([0.0])
    y0 = float(b._sheet_y0(x)[0])
    key = np.array([y0 + travel[0], y0 + travel[3] + b.sheet_s * 5.0])
    z = np.array([0.0, 5.0])
    frame = np.array([0.0, 3.0])
    g = np.zeros(2)
    h_lo = np.full((4, 1), np.nan)
    h_hi = np.full((4, 1), np.nan)
    if hole is not None:
        h_lo[1, 0], h_hi[1, 0] = hole
    elif np.isfinite(between_z):
        h_lo[1, 0], h_hi[1, 0] = between_z, np.inf  # a sample: proves the surface went on at least as high
    col_of = int(np.argmin(np.abs(b.grid_x)))
    return b._between_agree(g + col_of, key, z, frame, np.array([True]), h_lo, h_hi, travel, 0, col_of)


def test_what_the_frames_between_saw_bounds_the_join(builder_args):
    """The chord A -> B meets frame 1's sheet at a third of its travel: ~1.7 mm up."""
    b = fresh(builder_args)
    assert _between_column(b, np.nan)[0]                      # nothing seen: nothing against the join
    assert _between_column(b, 1.7)[0]                         # a sample on the chord
    assert _between_column(b, 0.2)[0]                         # a sample below it: noise a join smooths over
    assert not _between_column(b, 4.0)[0]                     # the surface went on higher: a step
    assert _between_column(b, np.nan, hole=(1.2, 2.4))[0]     # a dropout the chord passes through
    assert not _between_column(b, np.nan, hole=(4.8, 5.1))[0]  # a dropout on the top either side: a step
    assert not _between_column(b, np.nan, hole=(-0.1, 0.1))[0]  # ... or on the belt either side



def _chord_end_scan(calibration, *, source_height_mm, chord_from) -> tuple[ScanBuilder, int, float]:
    """Column k, 40 mm off the camera's x, on the paper rig (its sheet leans so that a part's shadow falls on the
    side the sheet sweeps first): frames 0..2 see the belt everywhere, frames 5..10 a flat 10 mm top over k and 30
    columns either side. Frames 3 and 4 see the belt at k and inwards, and the top from `chord_from` columns
    outwards of k on (the top's chord on their sheets ends there, a curved rim; None: the belt everywhere).
    Returns the builder, k and the first top sample's y."""
    b = ScanBuilder(calibration, ScanParams(source_height_mm=source_height_mm))
    assert b.sheet_s > 0  # the shadow is swept first: the frames before the top's first sample bound its rim
    n = len(b.grid_x)
    k = int(np.argmin(np.abs(b.grid_x - (b._camera0[0] + 40.0))))
    for frame in range(11):
        z = np.zeros(n)
        if frame >= 5:
            z[k - 30:k + 31] = 10.0
        elif frame >= 3 and chord_from is not None:
            z[k + chord_from:k + 31] = 10.0
        add_profile(b, frame, z, frame * 0.5)  # 0.5 mm of sheet travel a frame
    return b, k, float(b._rows_y[5][k])


def test_with_the_generators_height_a_rim_is_bounded_by_the_ray_that_went_on(builder_args):
    """Frames 3 and 4 saw the belt in column k. The fan's ray through the top's height there (from a generator 250 mm
    up) would land ~8 columns outwards: where the top's chord on their sheets goes on from the next column, that ray
    would have met the top half way and at its landing column, no proof of air, so the rim lies up to frame 2's
    sheet (half way: 0.75 mm before the first top sample). Frame 4's sheet bounds it (0.25 mm) without the
    generator's height, when those frames saw the belt everywhere, and when the chord begins only at the landing
    column (the ray passed over the belt half way: it met the chord's side, if anything)."""
    for height, chord_from, reach in ((250.0, 1, 0.75), (None, 1, 0.25), (250.0, None, 0.25), (250.0, 7, 0.25)):
        b, k, y_top = _chord_end_scan(builder_args, source_height_mm=height, chord_from=chord_from)
        hm = b.heightmap(y_top - 3.0, y_top + 2.0)
        col = hm.z[:, k]
        top = np.isfinite(col) & (col > 5.0)
        first = float(hm.ys[np.flatnonzero(top)[0]])
        # the flat top meets sheet f at y_top - (5 - f) * 0.5 mm: the split is half way to that limit
        assert first == pytest.approx(y_top - reach, abs=hm.pitch[1]), (height, chord_from, first - y_top)
        assert np.all(col[np.isfinite(col) & ~top] < 0.5)  # belt level before the step, no ramp
        # a map of a few columns (a part end's cut) is the whole map's there: the rays' landing columns are taken in
        crop = b.heightmap(y_top - 3.0, y_top + 2.0, columns=(k - 3, k + 4)).z[:, k - 3:k + 4]
        assert np.array_equal(crop, hm.z[:, k - 3:k + 4], equal_nan=True)


@pytest.mark.parametrize("bad", [0.0, -5.0, float("nan"), float("inf"), "300"])
def test_the_generators_height_is_checked(builder_args, bad):
    with pytest.raises(ValueError, match="source_height_mm"):
        ScanBuilder(builder_args, ScanParams(source_height_mm=bad))

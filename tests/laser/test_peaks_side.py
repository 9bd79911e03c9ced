"""Side stripes (PeakParams.side_support_cols, issue 10): a dim stripe on the taller side beside a brighter one is kept
where it continues a neighbour's stripe, not where it is a lone maximum or lies beside the bright one; off by default;
the C kernel and the numpy twin (full search and ROI) give the same. Frames: exact synthetic stripes (known centres)
and the envelope oracle's render of seed 10's dark, steep cylinder (its trailing rim: the top's stripe and the
belt's beyond it in the same columns)."""

import numpy as np
import pytest
from scipy.special import erf

from stripeline.edge.laser import native
from stripeline.edge.laser.peaks import PeakExtractor, PeakParams
from stripeline.edge.laser.roi import RoiPeaks

H, W = 240, 320
BACKENDS = ["numpy"] + (["native"] if native.load()[0] is not None else [])
BELT, TOP = 60.0, 150.0      # rows: the taller surface's stripe at higher rows (double="higher_row")
SIDE = PeakParams(double="higher_row", side_support_cols=4)


def band(centre, amplitude, sigma=1.3):
    """Pixel-integrated Gaussian stripes: centre (W,) rows (NaN: none) -> (H, W) grey levels."""
    rows = np.arange(H)[:, None]
    s2 = np.sqrt(2.0) * sigma
    c = np.where(np.isfinite(centre), centre, -100.0)
    return amplitude * sigma * np.sqrt(2 * np.pi) * 0.5 * (erf((rows + 0.5 - c) / s2) - erf((rows - 0.5 - c) / s2))


def rim_frame(seed=0, top_share=0.3, top_row=TOP):
    """A part's dark top (columns 100-199) and the belt's bright stripe: the belt hidden under the top in 100-149
    (the top's stripe alone there), both stripes in 150-199 (the top's at top_share of the belt's), belt elsewhere."""
    cols = np.arange(W)
    belt = np.where((cols >= 100) & (cols < 150), np.nan, BELT + 0.01 * cols)
    top = np.where((cols >= 100) & (cols < 200), top_row + 0.02 * (cols - 100), np.nan)
    image = 12.0 + band(belt, 170.0) + band(top, 170.0 * top_share)
    image += np.random.default_rng(seed).normal(0.0, 1.5, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8), belt, top


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_dim_top_stripe_continuing_its_neighbours_is_kept_over_the_belts(backend):
    frame, belt, top = rim_frame()
    today = PeakExtractor(frame.shape, frame.dtype, PeakParams(double="higher_row"), backend=backend)(frame)[0]
    got, quality = PeakExtractor(frame.shape, frame.dtype, SIDE, backend=backend)(frame)
    # off (the default): the brighter belt's stripe wherever both are
    assert np.abs(today[150:200] - belt[150:200]).max() < 0.1
    # on: the 4 columns next to the top's own stripe continue it; beyond them the belt's (no chaining)
    assert np.abs(got[100:154] - top[100:154]).max() < 0.3   # (a dim stripe: its noise; the belt lies 90 rows off)
    assert ((quality[150:154] > 0) & (quality[150:154] <= 0.5)).all()   # a side stripe: never a single's trust
    assert np.abs(got[155:200] - belt[155:200]).max() < 0.1
    np.testing.assert_array_equal(got[:100], today[:100])
    np.testing.assert_array_equal(got[200:], today[200:])


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_lone_maximum_or_a_stripe_beside_the_bright_one_is_not_taken(backend):
    cols = np.arange(W)
    belt = BELT + 0.01 * cols
    image = 12.0 + band(belt, 170.0) + np.random.default_rng(1).normal(0.0, 1.5, (H, W))
    # the same dim stripe-shaped maximum on the taller side in two columns: 38, within 4 of columns 30-35 where a
    # bright stripe at that row wins (a double stripe, taller side), and 120, next to nothing at that row
    speck = np.full(W, np.nan)
    speck[[38, 120]] = 180.3
    image += band(speck, 60.0)
    image += band(np.where((cols >= 30) & (cols < 36), 180.3, np.nan), 170.0)
    near = np.where((cols >= 200) & (cols < 260), belt + 12.0, np.nan)   # a dimmer stripe 12 rows beside (a mirror's)
    image += band(near, 60.0)
    image[:, 200:204] = 12.0 + band(near, 170.0)[:, 200:204]               # ... alone in 4 columns: the support
    frame = np.clip(np.round(image), 0, 255).astype(np.uint8)
    got = PeakExtractor(frame.shape, frame.dtype, SIDE, backend=backend)(frame)[0]
    assert abs(got[38] - 180.3) < 0.3                       # continues its neighbours' stripe: taken
    assert abs(got[120] - belt[120]) < 0.1                  # the same maximum alone: not taken
    assert np.abs(got[204:260] - belt[204:260]).max() < 0.1   # under side_min_gap_px (16) from the bright one
    wide = PeakExtractor(frame.shape, frame.dtype, PeakParams(double="higher_row", side_support_cols=4, side_min_gap_px=8),
                         backend=backend)(frame)[0]
    assert np.abs(wide[204:208] - near[204:208]).max() < 0.3   # the gap is what kept it out


@pytest.mark.parametrize("kwargs", [dict(side_support_cols=-1), dict(side_support_cols=1.5), dict(side_support_cols=True),
                                    dict(side_support_cols=65), dict(side_support_px=float("nan")),
                                    dict(side_support_px=-1.0), dict(side_min_gap_px=float("inf"))])
def test_bad_side_settings_are_refused_by_name(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        PeakExtractor((H, W), np.uint8, PeakParams(double="higher_row", **kwargs))


@pytest.fixture(scope="module")
def envelope_rim():
    """Envelope seed 10 (the oracle's render), frames 90-125: the trailing rim of its dark, steep cylinder."""
    from stripeline.sim.envelope import random_scene, render_scan

    return np.stack(render_scan(random_scene(10)).frames[90:126])


@pytest.mark.skipif(len(BACKENDS) < 2, reason="the C peak kernel is not built")
@pytest.mark.parametrize("double", ["higher_row", "lower_row"])
def test_c_kernel_and_numpy_twin_agree_on_side_stripes(envelope_rim, double):
    frames = envelope_rim
    params = PeakParams(double=double, side_support_cols=4)
    results = {}
    for backend in BACKENDS:
        full = PeakExtractor(frames.shape[1:], frames.dtype, params, backend=backend).batch(frames)
        roi = RoiPeaks(frames.shape[1:], frames.dtype, params, backend=backend)
        results[backend] = full, roi.batch(frames), roi.stats
    for i in (0, 1):
        (a, qa), (b, qb) = results["native"][i], results["numpy"][i]
        assert np.array_equal(np.isfinite(a), np.isfinite(b))
        both = np.isfinite(a)
        assert np.abs(a[both] - b[both]).max() <= 1e-4 and np.abs(qa - qb).max() <= 1e-6
    assert results["native"][2] == results["numpy"][2]
    if double == "higher_row":   # this rig's taller side (ScanBuilder's pick): the rim's columns change
        off = PeakExtractor(frames.shape[1:], frames.dtype, PeakParams(double=double), backend="native").batch(frames)[0]
        changed = ~np.isclose(np.nan_to_num(off, nan=-1.0), np.nan_to_num(results["native"][0][0], nan=-1.0), atol=1e-4)
        assert changed.sum() >= 10

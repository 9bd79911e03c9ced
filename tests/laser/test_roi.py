"""ROI peaks (laser/roi.py): per-column windows round the previous stripe give the full search's peaks where the
stripe stays in them (a rendered scan; a part's front entering, a step, a dropout), a stripe that leaves them is
found in the same frame by searching those columns again, one that appears away from them within refresh_frames,
and the C kernel and its numpy twin agree. Frames: the sim's laser renderer (an independent model of the camera)
and clean synthetic stripes with known centres. What a window cannot see (a reflection outside it) is tested too."""

import numpy as np
import pytest
from scipy.special import erf

from stripeline.edge.laser import native
from stripeline.edge.laser.peaks import PeakExtractor, PeakParams
from stripeline.edge.laser.roi import RoiPeaks
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, paper_parts, scan_frames

H, W = 240, 320
BACKENDS = ["numpy"] + (["native"] if native.load()[0] is not None else [])


def stripe(centre: np.ndarray, height: int = H, sigma: float = 1.3, amplitude: float = 170.0, seed: int = 0) -> np.ndarray:
    """A frame with a Gaussian stripe at `centre` (row per column; NaN: no stripe) over a noisy background."""
    rows = np.arange(height)[:, None]
    s2 = np.sqrt(2.0) * sigma
    c = np.where(np.isfinite(centre), centre, -100.0)
    band = amplitude * sigma * np.sqrt(2 * np.pi) * 0.5 * (erf((rows + 0.5 - c) / s2) - erf((rows - 0.5 - c) / s2))
    image = 12.0 + band + np.random.default_rng(seed).normal(0.0, 1.5, (height, len(centre)))
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def run(frames, backend, batch=1, **kwargs):
    """ROI positions of a frame sequence, and the full search's (ROI, full, roi)."""
    roi = RoiPeaks(frames.shape[1:], frames.dtype, backend=backend, **kwargs)
    full = PeakExtractor(frames.shape[1:], frames.dtype, backend=backend)
    got, expected = [], []
    for i in range(0, len(frames), batch):
        part = frames[i:i + batch]
        got.append(roi.batch(part)[0])
        expected.append(full.batch(part)[0])
    return np.concatenate(got), np.concatenate(expected), roi


def assert_same(a, b):
    """Acceptance equal, positions equal (the same arithmetic on the same rows)."""
    assert np.array_equal(np.isfinite(a), np.isfinite(b)), np.argwhere(np.isfinite(a) != np.isfinite(b))[:5]
    both = np.isfinite(a)
    assert np.abs(a[both] - b[both]).max(initial=0.0) <= 1e-5


@pytest.fixture(scope="module")
def rendered():
    calib = paper_calibration(image_size=(376, 240), mm_per_px=0.42)
    frames = [f for _, _, f, _ in scan_frames(calib, paper_parts(extras=False), BeltMotion(speed_mm_s=40.0, wobble=0.3), fps=40.0, seed=3)]
    return np.stack(frames)


@pytest.mark.parametrize("backend", BACKENDS)
def test_rendered_scan_gives_the_full_searchs_peaks_from_a_fraction_of_the_rows(rendered, backend):
    got, expected, roi = run(rendered, backend, batch=8)
    both = np.isfinite(expected) & np.isfinite(got)
    assert both.sum() > 0.5 * expected.size                       # the parts and the belt were seen
    differ = (np.isfinite(expected) != np.isfinite(got)) | (both & ~np.isclose(expected, got, rtol=0, atol=1e-5))
    # (on this scan: none; what could differ: a reflection or a new stripe far from every window, roi.py)
    assert np.mean(differ) < 1e-4
    s = roi.stats
    assert s.frames == len(rendered) and s.full <= len(rendered) // 48 + 2
    assert s.rows_per_frame < 0.4 * rendered.shape[1]              # windows, not the frame


@pytest.mark.skipif(len(BACKENDS) < 2, reason="the C peak kernel is not built")
def test_c_kernel_and_numpy_twin_agree(rendered):
    c_pos, _, c_roi = run(rendered[:120], "native", batch=8)
    n_pos, _, n_roi = run(rendered[:120], "numpy", batch=8)
    assert_same(c_pos, n_pos)
    assert c_roi.stats == n_roi.stats
    c_pos, _, c_roi = run(rendered[:60], "native", batch=8, margin_px=10, refresh_frames=7, max_research=3)
    n_pos, _, n_roi = run(rendered[:60], "numpy", batch=8, margin_px=10, refresh_frames=7, max_research=3)
    assert_same(c_pos, n_pos)
    assert c_roi.stats == n_roi.stats and c_roi.stats.lost > 0 and c_roi.stats.columns > 0


def moving(base: np.ndarray, n: int, drift: float = 0.4, seed: int = 0):
    """n frames of a stripe at `base` drifting `drift` rows a frame (as on a belt), and the centres."""
    centres = [base + drift * i for i in range(n)]
    return np.stack([stripe(c, seed=seed + i) for i, c in enumerate(centres)]), centres


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_part_front_entering_is_found_in_its_first_frame(backend):
    frames, centres = moving(np.full(W, 180.0), 6)
    front = centres[-1].copy()
    front[100:160] = 60.0                                          # a part's front: 120 rows up in 60 columns
    frames = np.concatenate([frames, stripe(front, seed=20)[None], stripe(front + 0.3, seed=21)[None]])
    got, expected, roi = run(frames, backend, max_research=80)
    assert_same(got, expected)
    assert np.abs(got[6, 100:160] - 60.0).max() < 0.2 and np.abs(got[7, 100:160] - 60.3).max() < 0.2
    s = roi.stats
    assert s.full == 1 and s.columns == 60                         # those columns alone, once
    got, expected, roi = run(frames, backend, max_research=20)     # more than max_research: the whole frame
    assert_same(got, expected)
    assert roi.stats.full == 2 and roi.stats.lost == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_step_and_a_slope_follow_as_the_full_search(backend):
    base = np.full(W, 170.0)
    base[120:200] = 110.0 + 0.25 * np.arange(80)                   # a part's top, sloping, 60 rows over the belt
    frames, _ = moving(base, 12, drift=-0.7)
    got, expected, roi = run(frames, backend)
    assert_same(got, expected)
    assert np.isfinite(got[:, 130:190]).all() and roi.stats.full == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_dropout_and_the_stripe_coming_back(backend):
    frames, centres = moving(np.full(W, 150.0), 4)
    dark = centres[-1].copy()
    dark[40:90] = np.nan                                            # occluded (a laser shadow)
    extra = [stripe(dark, seed=30), stripe(dark, seed=31), stripe(centres[-1], seed=32), stripe(centres[-1], seed=33)]
    got, expected, roi = run(np.concatenate([frames, np.stack(extra)]), backend)
    assert_same(got, expected)                                      # back where it was: in its neighbours' windows
    assert np.isnan(got[4:6, 42:88]).all() and np.isfinite(got[6:, 40:90]).all()
    assert roi.stats.full == 1 and roi.stats.columns >= 50          # those columns searched again once, not frames
    # back 30 rows up, where no window reaches: the dark groups were searched in full, the columns beside them in
    # windows widened to their new neighbours
    back = centres[-1].copy()
    back[40:90] = 120.0
    extra = [stripe(dark, seed=30), stripe(dark, seed=31)] + [stripe(back, seed=34 + i) for i in range(3)]
    got, expected, roi = run(np.concatenate([frames, np.stack(extra)]), backend)
    assert_same(got, expected)
    assert np.abs(got[6:, 40:90] - 120.0).max() < 0.2
    assert roi.stats.full == 1 and roi.stats.grown > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_what_a_window_cannot_see_a_reflection_outside_it(backend):
    frames, centres = moving(np.full(W, 170.0), 4, drift=0.0)
    reflected = [np.maximum(stripe(centres[-1], seed=40 + i), stripe(np.where(np.arange(W) < 60, 60.0, np.nan), seed=50 + i))
                 for i in range(6)]
    frames = np.concatenate([frames, np.stack(reflected)])
    got, expected, roi = run(frames, backend, refresh_frames=6)
    # the full search calls columns 0-59 double stripes (rejected); the windows do not see the reflection 110 rows
    # off until the next whole-frame search (frame 7: six window frames after frame 0), so they keep the stripe;
    # from then on those columns have none, and groups (8 columns) without a stripe are searched in full; 56-59
    # share their group with lit columns, so windows again
    assert np.isnan(expected[4:, :60]).all()
    assert np.isfinite(got[4:7, :60]).all() and np.abs(got[4:7, :60] - 170.0).max() < 0.2
    assert_same(got[7:, :56], expected[7:, :56])
    assert np.isfinite(got[8:, 56:60]).all()
    assert_same(got[:, 60:], expected[:, 60:])
    # a reflection inside the window (10 rows off, beyond the rival guard) is seen as the full search sees it
    near = np.stack([np.maximum(stripe(centres[-1], seed=60 + i), stripe(np.where(np.arange(W) < 60, 160.0, np.nan), seed=70 + i))
                     for i in range(3)])
    got, expected, _ = run(np.concatenate([frames[:4], near]), backend)
    assert_same(got, expected)
    with np.errstate(invalid="ignore"):
        assert (np.isnan(got[4:, :60]) | (np.abs(got[4:, :60] - 160.0) < 0.3)).all()   # a double stripe, or the other


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_stripe_away_from_the_windows_is_found_within_refresh_frames(backend):
    centre = np.full(W, np.nan)
    centre[:150] = 190.0                                            # only part of the line is lit
    roi = RoiPeaks((H, W), margin_px=12, refresh_frames=5, backend=backend)
    roi(stripe(centre))
    later = centre.copy()
    later[200:210] = 30.0                                           # a few columns light up far away
    found_at = None
    for i in range(1, 9):
        position, _ = roi(stripe(later, seed=i))
        if np.isfinite(position[200:210]).all():
            found_at = i
            break
    assert found_at is not None and found_at <= 5 + 1               # at most refresh_frames window frames in a row


def test_the_double_stripe_rule_inside_a_window_is_the_full_searchs():
    base = np.full(W, 150.0)
    frames = []
    for i in range(6):
        both = np.maximum(stripe(base, seed=i), stripe(base + 12.0, seed=100 + i, amplitude=150.0))
        frames.append(both)
    frames = np.stack(frames)
    for backend in BACKENDS:
        for double in ("lower_row", "higher_row"):
            params = PeakParams(double=double)
            roi = RoiPeaks((H, W), params=params, backend=backend)
            full = PeakExtractor((H, W), params=params, backend=backend)
            for frame in frames:
                got = roi(frame)[0]
                expected = full(frame)[0]
                assert_same(got, expected)
            assert np.abs(got[10:-10] - (150.0 if double == "lower_row" else 162.0)).max() < 0.2


@pytest.mark.parametrize("kwargs", [{"margin_px": 9}, {"margin_px": True}, {"max_research": 2.5},
                                    {"refresh_frames": -1}, {"refresh_frames": "8"}])
def test_bad_settings_are_refused_by_name(kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        RoiPeaks((H, W), **kwargs)


def test_a_frame_of_another_size_is_refused():
    roi = RoiPeaks((H, W))
    with pytest.raises(ValueError, match="shape"):
        roi(np.zeros((H, W + 1), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        roi(np.zeros((H, W), np.uint16))


def test_frames_narrower_than_a_tile_are_searched_whole():
    frame = stripe(np.full(16, 100.0))
    roi = RoiPeaks((H, 16))
    for _ in range(3):
        assert_same(roi(frame)[0], PeakExtractor((H, 16))(frame)[0])
    assert roi.stats.full == roi.stats.frames == 3

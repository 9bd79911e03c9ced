"""ROI peaks (laser/roi.py): the band round the previous stripe gives the full search's peaks, a stripe that
leaves the band is found in the same frame by a full search, one outside it within refresh_frames, and the
band is a fraction of the frame. Frames: the sim's laser renderer (an independent model of the camera) and
clean synthetic stripes with known centres."""

import numpy as np
import pytest
from scipy.special import erf

from stripeline.edge.laser.peaks import PeakExtractor
from stripeline.edge.laser.roi import RoiPeaks
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, paper_parts, scan_frames

H, W = 240, 320


def stripe(centre: np.ndarray, height: int = H, sigma: float = 1.3, amplitude: float = 170.0, seed: int = 0) -> np.ndarray:
    """A frame with a Gaussian stripe at `centre` (row per column; NaN: no stripe) over a noisy background."""
    rows = np.arange(height)[:, None]
    s2 = np.sqrt(2.0) * sigma
    c = np.where(np.isfinite(centre), centre, -100.0)
    band = amplitude * sigma * np.sqrt(2 * np.pi) * 0.5 * (erf((rows + 0.5 - c) / s2) - erf((rows - 0.5 - c) / s2))
    image = 12.0 + band + np.random.default_rng(seed).normal(0.0, 1.5, (height, len(centre)))
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def same_peaks(a, b):
    """Positions equal where both accept (to float32's rounding of the band's row offset), acceptance equal."""
    assert np.array_equal(np.isfinite(a), np.isfinite(b))
    both = np.isfinite(a)
    assert np.abs(a[both] - b[both]).max(initial=0.0) <= 1e-4


@pytest.fixture(scope="module")
def rendered():
    calib = paper_calibration(image_size=(376, 240), mm_per_px=0.42)
    frames = [f for _, _, f, _ in scan_frames(calib, paper_parts(extras=False), BeltMotion(speed_mm_s=40.0, wobble=0.3), fps=40.0, seed=3)]
    return np.stack(frames[:240])


def test_rendered_scan_gives_the_full_searchs_peaks_from_a_fraction_of_the_rows(rendered):
    full = PeakExtractor(rendered.shape[1:])
    roi = RoiPeaks(rendered.shape[1:])
    expected, _ = full.batch(rendered)
    got = np.concatenate([roi.batch(rendered[i:i + 8])[0] for i in range(0, len(rendered), 8)])
    both = np.isfinite(expected) & np.isfinite(got)
    assert both.sum() > 0.5 * expected.size                       # the parts and the belt were seen
    assert np.abs(expected[both] - got[both]).max() <= 1e-4
    # acceptance: the band holds the newest full search's level (the frame's own noise differs a little)
    assert np.mean(np.isfinite(expected) != np.isfinite(got)) < 0.002
    s = roi.stats
    assert s.frames == len(rendered) and s.full < 0.5 * s.frames
    assert s.rows_searched < 0.7 * s.frames * rendered.shape[1]   # a band, not the frame


def test_a_stripe_that_jumps_out_of_the_band_is_found_in_that_frame():
    base = np.full(W, 180.0)
    roi = RoiPeaks((H, W), margin_px=12)
    full = PeakExtractor((H, W))
    for i in range(4):
        roi(stripe(base + 0.3 * i, seed=i))
    assert roi.band() is not None and roi.band()[1] - roi.band()[0] < H / 2
    jumped = base.copy()
    jumped[100:160] = 60.0                                          # a part's front: 120 rows up in 60 columns
    frame = stripe(jumped, seed=9)
    position, _ = roi(frame)
    same_peaks(position, full(frame)[0])
    assert np.abs(position[100:160] - 60.0).max() < 0.2 and roi.stats.lost == 1
    position, _ = roi(stripe(jumped, seed=10))                      # the band now holds both
    assert roi.stats.full == 2 and np.abs(position[100:160] - 60.0).max() < 0.2


def test_a_stripe_outside_the_band_is_found_within_refresh_frames():
    centre = np.full(W, np.nan)
    centre[:150] = 190.0                                            # only part of the line is lit
    roi = RoiPeaks((H, W), margin_px=10, refresh_frames=5)
    roi(stripe(centre))
    later = centre.copy()
    later[200:210] = 30.0                                           # a few columns light up far away (< lost_columns new)
    found_at = None
    for i in range(1, 8):
        position, _ = roi(stripe(later, seed=i))
        if np.isfinite(position[200:210]).all():
            found_at = i
            break
    assert found_at is not None and found_at <= 5 + 1        # at most refresh_frames band searches in a row


@pytest.mark.parametrize("kwargs", [{"margin_px": 0}, {"margin_px": True}, {"lost_columns": 2.5},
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

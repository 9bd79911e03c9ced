"""A bright top's clipped stripe (saturated over several rows, across the 4-row blocks) is centred, in C and numpy alike."""

import numpy as np
import pytest
from scipy.special import erf

from stripeline.edge.laser import native
from stripeline.edge.laser.peaks import PeakExtractor
from stripeline.edge.laser.roi import RoiPeaks

BACKENDS = ["numpy"] + (["native"] if native.load()[0] is not None else [])


def clipped_frames(seed, n=6, height=240, width=320, amplitude=480.0, sigma=2.2):
    """Pixel-integrated Gaussian stripes whose peak (480 DN, as an albedo-0.65 top in the envelope scenes) is
    clipped to 8 bits: 5-9 saturated rows, the centre swept through every sub-pixel phase and block offset.
    Read noise only (a speckle dip splits the saturated run; the envelope scenes cover that). (frames, centres)."""
    rng = np.random.default_rng(seed)
    rows = np.arange(height)[:, None]
    s2 = np.sqrt(2.0) * sigma
    frames, centres = [], []
    for i in range(n):
        centre = 100.0 + 10.0 * i / n + np.arange(width) * (4.0 / width) + 12 * np.sin(np.arange(width) / 40.0 + i)
        stripe = amplitude * sigma * np.sqrt(2 * np.pi) * 0.5 * (erf((rows + 0.5 - centre) / s2) - erf((rows - 0.5 - centre) / s2))
        image = 12.0 + stripe + rng.normal(0.0, 1.5, stripe.shape)
        frames.append(np.clip(np.round(image), 0, 255).astype(np.uint8))
        centres.append(centre)
    return np.stack(frames), np.stack(centres)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_saturated_stripe_is_centred_not_pulled_to_its_first_rows(backend):
    """The old rule took the middle of the saturated rows inside the first block only: 0.5-1.1 px towards lower
    rows on such stripes (issue 10: bright tops read 0.14-0.3 mm low). Full search and the ROI windows."""
    frames, truth = clipped_frames(1)
    assert ((frames == 255).sum(axis=1) >= 5).mean() > 0.9  # the case in hand: clipped over several rows
    full, _ = PeakExtractor(frames.shape[1:], np.uint8, backend=backend).batch(frames)
    roi, _ = RoiPeaks(frames.shape[1:], np.uint8, backend=backend).batch(frames)
    for name, position in (("full search", full), ("roi windows", roi)):
        ok = np.isfinite(position)
        assert ok.mean() > 0.99, f"{name}: {1 - ok.mean():.1%} of columns rejected"
        error = position[ok] - truth[ok]
        assert abs(float(np.mean(error))) < 0.05, f"{name} ({backend}): mean bias {np.mean(error):+.3f} px"
        assert float(np.abs(error).max()) < 0.35, f"{name} ({backend}): worst {np.abs(error).max():.3f} px"


@pytest.mark.skipif(len(BACKENDS) < 2, reason="the C peak kernel is not built here")
def test_c_and_numpy_agree_on_saturated_runs():
    """The twins' run rule is one rule: identical results, runs broken by a dip included (a dark row punched in)."""
    frames, _ = clipped_frames(2)
    rng = np.random.default_rng(3)
    f, c = rng.integers(len(frames), size=400), rng.integers(frames.shape[2], size=400)
    for fi, ci in zip(f, c):
        sat = np.flatnonzero(frames[fi, :, ci] == 255)
        if len(sat) > 2:
            frames[fi, sat[len(sat) // 2], ci] = 200
    a = PeakExtractor(frames.shape[1:], np.uint8, backend="numpy").batch(frames)
    b = PeakExtractor(frames.shape[1:], np.uint8, backend="native").batch(frames)
    np.testing.assert_allclose(a[0], b[0], atol=1e-4)
    np.testing.assert_allclose(a[1], b[1], atol=1e-5)
    ra = RoiPeaks(frames.shape[1:], np.uint8, backend="numpy").batch(frames)
    rb = RoiPeaks(frames.shape[1:], np.uint8, backend="native").batch(frames)
    np.testing.assert_allclose(ra[0], rb[0], atol=1e-4)
    np.testing.assert_allclose(ra[1], rb[1], atol=1e-5)

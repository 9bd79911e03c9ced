"""The peak window on a wide, speckled stripe (a top facing the light at grazing incidence): +-4 rows see it whole."""

import numpy as np
import pytest
from scipy.special import erf

from stripeline.edge.laser.peaks import PeakExtractor, PeakParams


def speckled_frame(sigma, seed, height=200, width=600, amplitude=60.0, speckle=0.5):
    """A wavy Gaussian stripe (pixel-integrated) under multiplicative gamma speckle and read noise: (frame, centres)."""
    rng = np.random.default_rng(seed)
    centre = height / 2 + 20 * np.sin(np.arange(width) / 50.0) + rng.uniform(-0.5, 0.5, width)
    rows = np.arange(height)[:, None]
    s2 = np.sqrt(2.0) * sigma
    stripe = amplitude * sigma * np.sqrt(2 * np.pi) * 0.5 * (erf((rows + 0.5 - centre) / s2) - erf((rows - 0.5 - centre) / s2))
    k = 1.0 / speckle ** 2
    image = 15.0 + stripe * rng.gamma(k, 1.0 / k, stripe.shape) + rng.normal(0.0, 1.5, stripe.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8), centre


def centre_errors(params, sigma):
    errors, found = [], []
    for seed in range(4):
        frame, truth = speckled_frame(sigma, seed)
        position, _ = PeakExtractor(frame.shape, frame.dtype, params, backend="numpy")(frame)
        ok = np.isfinite(position)
        found.append(ok.mean())
        errors.append(np.abs(position[ok] - truth[ok]))
    return np.concatenate(errors), float(np.mean(found))


@pytest.mark.parametrize("sigma", [2.0, 2.6])
def test_a_wide_speckled_stripe_is_centred_by_the_default_window(sigma):
    """Twice the belt's stripe width (as on a top 20-30 deg from grazing): the default +-4 window halves the error of
    a +-3 one, which fitted a speckle grain inside the stripe (issue 10: such tops read 0.2-0.3 mm high)."""
    errors, found = centre_errors(PeakParams(), sigma)
    narrow, narrow_found = centre_errors(PeakParams(half_window=3), sigma)
    assert found >= 0.94 and found >= narrow_found
    assert errors.mean() <= 0.65, f"mean centre error {errors.mean():.3f} px on a sigma {sigma} px speckled stripe"
    assert errors.mean() <= 0.7 * narrow.mean()

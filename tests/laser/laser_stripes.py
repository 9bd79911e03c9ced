"""Clean synthetic laser stripes with known sub-pixel centres (pixel-integrated Gaussians), for the tests."""

import numpy as np
from scipy.special import erf


def stripe_frame(height, width, seed=0, sigma=1.4, amplitude=180.0, background=10.0, noise=0.0, ramp=0.0, dtype=np.uint8):
    """(frame, true centre row per column): a wavy stripe over a background (+ an optional left-right ramp)."""
    rng = np.random.default_rng(seed)
    cols = np.arange(width)
    centre = height / 2 + height / 5 * np.sin(cols / 37.0 + seed) + rng.uniform(-0.5, 0.5, width)
    rows = np.arange(height)[:, None]
    s2 = np.sqrt(2.0) * sigma
    # exact integral of the Gaussian over each pixel, scaled so the continuous peak is `amplitude`
    stripe = amplitude * sigma * np.sqrt(2 * np.pi) * 0.5 * (erf((rows + 0.5 - centre) / s2) - erf((rows - 0.5 - centre) / s2))
    image = background + ramp * cols[None, :] / width + stripe + rng.normal(0.0, noise, (height, width))
    top = np.iinfo(dtype).max
    scale = 257.0 if dtype == np.uint16 else 1.0
    return np.clip(np.round(image * scale), 0, top).astype(dtype), centre

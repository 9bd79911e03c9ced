"""A curved top's max height: the apex of a quadratic fitted round its highest region, not the largest noisy mean."""

import math

import numpy as np

from stripeline.edge.laser.scan import HeightMap
from stripeline.edge.parts.measure import fit_apex, measure
from stripeline.edge.parts.segment import segment


def noisy_cap(seed, radius=14.0, height=6.0, pitch=0.21, noise=0.1, column_noise=0.08):
    """A sphere cap on the belt (apex `height`), cell noise and a per-column offset (a camera's column noise)."""
    rng = np.random.default_rng(seed)
    rho = (radius ** 2 + height ** 2) / (2 * height)
    n = int(2 * (radius + 4) / pitch)
    xs = (np.arange(n) - n / 2) * pitch
    xx, yy = np.meshgrid(xs, xs)
    r2 = xx ** 2 + yy ** 2
    z = np.where(r2 < radius ** 2, np.sqrt(np.maximum(rho ** 2 - r2, 0.0)) - (rho - height), 0.0)
    z = z + rng.normal(0.0, noise, z.shape) + rng.normal(0.0, column_noise, n)[None, :]
    return HeightMap(z.astype(np.float32), float(xs[0]), float(xs[0]), (pitch, pitch))


def test_a_noisy_cap_reads_its_apex_not_its_largest_mean():
    errors, old = [], []
    for seed in range(4):
        hm = noisy_cap(seed)
        [region] = segment(hm)
        record = measure(hm, region)
        assert record["top_model"] == "robust"
        errors.append(record["max_height_mm"] - 6.0)
        # what the 3x3 mean's maximum alone says (the previous estimate): biased high by the noise
        from scipy import ndimage
        old.append(float(ndimage.uniform_filter(hm.z.astype(float), 3).max()) - 6.0)
        assert 0 < record["max_height_sd_mm"] < 0.05
    assert max(abs(e) for e in errors) <= 0.05, errors
    assert min(old) > 0.08, old  # the test can fail: the old estimate would (0.1-0.16 mm high here)


def test_no_apex_where_the_top_is_not_a_cap():
    xx, yy = np.meshgrid(np.arange(60) * 0.2, np.arange(60) * 0.2)
    top = np.ones_like(xx, dtype=bool)
    saddle = 5.0 + 0.02 * (xx - 6) ** 2 - 0.02 * (yy - 6) ** 2
    assert fit_apex(xx, yy, saddle, top, float(saddle.max())) is None
    ramp = 5.0 + 0.3 * xx  # highest at the edge: no apex inside
    assert fit_apex(xx, yy, ramp, top, float(ramp.max())) is None
    bowl = 5.0 - 0.05 * ((xx - 6) ** 2 + (yy - 6) ** 2)
    apex, sd = fit_apex(xx, yy, bowl, top, float(bowl.max()))
    assert math.isclose(apex, 5.0, abs_tol=1e-6) and sd < 1e-6

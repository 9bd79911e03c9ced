"""measure's speed hunks (issue 16, round 5) compute what they computed before, bit for bit: the erosion by shifted
views against scipy.ndimage.binary_erosion, the robust plane fit against its implementation at commit 4e29838
kept here verbatim, on random masks and tops (noise, outliers, unseen cells, too few cells, rounds run out)."""

import numpy as np
from scipy import ndimage

from stripeline.edge.parts.measure import _eroded, fit_plane


def previous_fit_plane(x, y, z, *, rounds: int = 3):
    """measure.fit_plane at 4e29838, unchanged but for its docstring."""
    design = np.column_stack([np.ones(len(x)), x - x.mean(), y - y.mean()])
    keep = np.isfinite(z)
    coef = np.zeros(3)
    for _ in range(rounds + 1):
        if keep.sum() < 3:
            break
        coef, *_ = np.linalg.lstsq(design[keep], z[keep], rcond=None)
        residual = z - design @ coef
        sigma = 1.4826 * float(np.median(np.abs(residual[keep])))
        new = np.isfinite(z) & (np.abs(residual) <= 3.0 * max(sigma, 0.02))
        if np.array_equal(new, keep):
            break
        keep = new
    residual = (z - design @ coef)[keep]
    n = int(keep.sum())
    rms = float(np.sqrt(np.mean(residual ** 2))) if n else float("inf")
    dof = max(n - 3, 1)
    try:
        cov = np.linalg.inv(design[keep].T @ design[keep]) * float(residual @ residual) / dof
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    return coef, n / max(len(z), 1), rms, cov


def test_the_erosion_is_scipys():
    rng = np.random.default_rng(3)
    square = np.ones((3, 3), bool)
    for shape in [(0, 0), (0, 4), (1, 1), (1, 6), (2, 2), (3, 9), (41, 37), (98, 120)]:
        for share in (0.6, 0.95, 1.0):
            mask = rng.random(shape) < share
            if min(shape) > 10:                    # a part-like blob with holes, not only noise
                yy, xx = np.mgrid[:shape[0], :shape[1]]
                mask = (((yy - shape[0] / 2) ** 2 + (xx - shape[1] / 2) ** 2) < (shape[0] / 2.5) ** 2) & mask
            for iterations in (1, 2, 3):
                assert np.array_equal(_eroded(mask, iterations), ndimage.binary_erosion(mask, iterations=iterations))
                assert np.array_equal(_eroded(mask, iterations, square=True),
                                      ndimage.binary_erosion(mask, structure=square, iterations=iterations))
    assert _eroded(np.ones((5, 5), bool)).sum() == 9           # it does erode: the 3 x 3 inside stays


def test_the_plane_fit_is_the_previous_one():
    """fit_plane solves the normal equations (issue 16: a third of lstsq's cost): the same cells kept, the same
    plane, RMS and covariance to rounding (1e-12 mm on tops of tens of mm), also for outliers, unseen cells, a
    noise-free top and too few cells."""
    rng = np.random.default_rng(9)
    cases = []
    for n, outliers, unseen in ((6000, 0.0, 0.0), (5000, 0.03, 0.02), (800, 0.2, 0.1), (40, 0.3, 0.0), (5, 0.0, 0.0),
                                (3, 0.0, 0.4)):
        x, y = rng.uniform(-20, 20, n), rng.uniform(100, 140, n)
        z = 12.0 + 0.05 * x - 0.2 * (y - 120) + rng.normal(0, 0.03, n)
        bad = rng.random(n) < outliers
        z[bad] += rng.normal(0, 2.0, bad.sum())
        z[rng.random(n) < unseen] = np.nan
        cases.append((x, y, z))
    x, y, _ = cases[0]
    cases.append((x, y, 5.0 + 0.0 * x))                          # noise-free: every cell kept at once
    cases.append((x, y, np.where(np.arange(len(x)) < 2, 1.0, np.nan)))   # under 3 cells: no fit
    for x, y, z in cases:
        for rounds in (0, 1, 3):
            now, before = fit_plane(x, y, z, rounds=rounds), previous_fit_plane(x, y, z, rounds=rounds)
            assert now[1] == before[1]                                    # the same inliers
            assert np.allclose(now[0], before[0], rtol=0, atol=1e-12)
            assert now[2] == before[2] or abs(now[2] - before[2]) <= 1e-12
            assert np.allclose(now[3], before[3], rtol=1e-9, atol=1e-18, equal_nan=True)

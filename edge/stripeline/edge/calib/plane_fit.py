"""Robust plane fitting (RANSAC then least squares on the inliers) with residuals and a degeneracy check."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..calibration import Plane
from ..errors import StripelineError


class PlaneFitError(StripelineError):
    """Too few or degenerate points for a plane, or a fit too poor to trust; says which."""


@dataclass
class PlaneFit:
    plane: Plane
    inliers: np.ndarray  # bool mask over the input points
    residual_rms: float  # mm, over the inliers
    residual_max: float
    spread: np.ndarray  # singular values of the centred inliers / sqrt(n): extent along the plane's axes


def _lsq_plane(points: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    centre = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[2]
    return normal, float(normal @ centre), s / np.sqrt(len(points))


def fit_plane(points: np.ndarray, *, threshold: float = 0.5, iterations: int = 300, min_width: float = 1.0,
              rng: np.random.Generator | None = None, what: str = "points") -> PlaneFit:
    """Plane through `points` (N, 3); inliers within `threshold` mm of the RANSAC plane, then refitted.

    `min_width` (mm): the points must spread at least this much (RMS) across their main line, or
    they fix no plane (e.g. the laser seen on one board pose only: a single line).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) < 10:
        raise PlaneFitError(f"only {len(points)} {what}: need at least 10 to fit a plane")
    _, _, spread = _lsq_plane(points)
    if spread[1] < min_width:
        raise PlaneFitError(f"the {what} lie on one line (width {spread[1]:.2f} mm across it): a plane needs two "
                            f"or more lines, e.g. the plate at a second height or tilt")
    rng = rng if rng is not None else np.random.default_rng(12345)
    n = len(points)
    picks = rng.integers(0, n, size=(iterations, 3))
    a, b, c = points[picks[:, 0]], points[picks[:, 1]], points[picks[:, 2]]
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1)
    good = lengths > 1e-9
    normals, a = normals[good] / lengths[good, None], a[good]
    # All hypotheses scored at once: (H, N) distances; H*N stays a few million at most.
    dist = np.abs(points @ normals.T - np.sum(normals * a, axis=1)).T
    best = int(np.argmax(np.sum(dist < threshold, axis=1)))
    inliers = dist[best] < threshold
    for _ in range(3):
        normal, d, spread = _lsq_plane(points[inliers])
        resid = points @ normal - d
        inliers = np.abs(resid) < threshold
    normal, d, spread = _lsq_plane(points[inliers])
    resid = points[inliers] @ normal - d
    return PlaneFit(Plane(normal, d), inliers, float(np.sqrt(np.mean(resid ** 2))), float(np.max(np.abs(resid))), spread)

"""oneshot.single.find_edges for the colour head's time budget: the same arithmetic, per-channel reductions spelt out.

numpy's reductions over a last axis of three (sum, max over the colour channels) run several times slower than
the same sums written channel by channel; this is single.find_edges with those written out (local
normalisation, no white frame: the one-shot case).  tests/colour/test_colour_edges.py holds it equal to
single.find_edges, so the decoder's rules keep one home there.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..oneshot.single import Edges
from ..oneshot.transitions import NO_CHANGE, signed_code


def find_edges_local(norm: np.ndarray, valid: np.ndarray, *, window: int = 15, threshold: float = 0.5,
                     min_strength: float = 0.35, min_contrast: float = 0.05) -> Edges:
    """single.find_edges(norm, valid, local=True, ...) with its channel reductions written out."""
    g = norm[:, 1:] - norm[:, :-1]
    k = np.ones((1, window), np.uint8)
    rng = cv2.dilate(norm, k) - cv2.erode(norm, k)
    rng = cv2.blur(rng, (window, 1))
    top = np.maximum(np.maximum(rng[..., 0], rng[..., 1]), rng[..., 2])[..., None]
    rng = np.maximum(rng, np.maximum(0.25 * top, min_contrast))
    r = 0.5 * (rng[:, 1:] + rng[:, :-1])
    g = g / r
    a = np.abs(g)
    s = a[..., 0] + a[..., 1] + a[..., 2]
    peak = np.zeros_like(s, bool)
    peak[:, 1:-1] = (s[:, 1:-1] > s[:, :-2]) & (s[:, 1:-1] >= s[:, 2:]) & (s[:, 1:-1] >= min_strength)
    ok = valid[:, 1:] & valid[:, :-1]
    peak &= ok
    rows, cols = np.nonzero(peak)
    sl, sc, sr = s[rows, cols - 1], s[rows, cols], s[rows, cols + 1]
    ll, lc, lr = (np.log(np.maximum(v, 1e-6)) for v in (sl, sc, sr))
    den = ll - 2 * lc + lr
    off = np.where(den < 0, 0.5 * (ll - lr) / np.where(den < 0, den, -1), 0.0)
    x = cols + 0.5 + np.clip(off, -0.5, 0.5)
    # the plateau difference across each edge (pixels j-1 and j+2), only where there are edges
    inner = (cols >= 1) & (cols <= norm.shape[1] - 3)
    cl, cr = np.clip(cols - 1, 0, None), np.minimum(cols + 2, norm.shape[1] - 1)
    d = np.where(inner[:, None], (norm[rows, cr] - norm[rows, cl]) / r[rows, cols], 0.0)
    ratio = np.abs(d)
    sign = np.where(ratio > threshold, np.sign(d), 0).astype(int)
    conf = np.clip(np.abs(ratio - threshold) / threshold, 0, 1).min(axis=1)
    code = signed_code(sign)
    code = np.where(conf >= 0.15, code, NO_CHANGE)
    return Edges(rows, x, code, conf)

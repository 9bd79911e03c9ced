"""single.find_edges (channel reductions written out, plateau differences only at edges: the colour head's per-shot
speed) gives what its previous, plainly written form gives, to the bit, in both normalisations."""

import cv2
import numpy as np

from stripeline.edge.oneshot.single import Edges, find_edges, normalise
from stripeline.edge.oneshot.transitions import NO_CHANGE, signed_code


# The previous find_edges, verbatim (numpy reductions over the channel axis, plateau differences everywhere).
def reference_find_edges(norm: np.ndarray, valid: np.ndarray, *, local: bool, window: int = 15, threshold: float = 0.5,
               min_strength: float = 0.35, min_contrast: float = 0.05) -> Edges:
    """Colour edges along every row: local maxima of the summed per-channel change, each channel's sign.

    `local`: scale each channel by its local range along the row (no white frame); otherwise the
    normalised image is used as is (a flip is about 1).
    """
    h, w = norm.shape[:2]
    g = norm[:, 1:] - norm[:, :-1]  # (h, w-1, 3): change between pixel j and j+1, located at j + 0.5
    # The plateau difference across the edge (pixels j-1 and j+2; edges are blurred over ~2 px) is the
    # symbol's evidence.
    g2 = np.zeros_like(g)
    g2[:, 1:-1] = norm[:, 3:] - norm[:, :-3]
    if local:
        # Each channel's changes relative to its local range along the row.  The range is smoothed and
        # divides the differences (not the image), so its steps where the window passes an edge make no
        # false edges.  A channel that does not flip in the window has only noise as its range: floor it
        # at a share of the strongest channel's range, and at an absolute contrast.
        k = np.ones((1, window), np.uint8)
        rng = cv2.dilate(norm, k) - cv2.erode(norm, k)
        rng = cv2.blur(rng, (window, 1))
        rng = np.maximum(rng, np.maximum(0.25 * rng.max(axis=2, keepdims=True), min_contrast))
        r = 0.5 * (rng[:, 1:] + rng[:, :-1])
        g, g2 = g / r, g2 / r
    strength = np.abs(g).sum(axis=2)
    s = strength
    peak = np.zeros_like(s, bool)
    peak[:, 1:-1] = (s[:, 1:-1] > s[:, :-2]) & (s[:, 1:-1] >= s[:, 2:]) & (s[:, 1:-1] >= min_strength)
    ok = valid[:, 1:] & valid[:, :-1]
    peak &= ok
    rows, cols = np.nonzero(peak)
    sl, sc, sr = s[rows, cols - 1], s[rows, cols], s[rows, cols + 1]
    # Sub-pixel: a Gaussian through the three samples (the blurred edge's change profile is close to one;
    # a parabola locks onto pixel positions by up to 0.2 px).
    ll, lc, lr = (np.log(np.maximum(v, 1e-6)) for v in (sl, sc, sr))
    den = ll - 2 * lc + lr
    off = np.where(den < 0, 0.5 * (ll - lr) / np.where(den < 0, den, -1), 0.0)
    x = cols + 0.5 + np.clip(off, -0.5, 0.5)
    d = g2[rows, cols]  # (N, 3)
    ratio = np.abs(d)
    sign = np.where(ratio > threshold, np.sign(d), 0).astype(int)
    # Confidence: the least clear channel's distance from the threshold, 1 = a full flip or none at all.
    conf = np.clip(np.abs(ratio - threshold) / threshold, 0, 1).min(axis=1)
    code = signed_code(sign)
    code = np.where(conf >= 0.15, code, NO_CHANGE)
    return Edges(rows, x, code, conf)


def _assert_same(a, b):
    np.testing.assert_array_equal(a.row, b.row)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(a.code, b.code)
    np.testing.assert_allclose(a.conf, b.conf, rtol=0, atol=1e-6)


def test_same_edges_as_the_plain_form(part_shots):
    for kind, parts, scene, image, truth in part_shots[:2]:
        norm, valid = normalise(image[100:400, 50:600])
        got = find_edges(norm, valid, local=True)
        assert len(got.x) > 1000
        _assert_same(got, reference_find_edges(norm, valid, local=True))
        # with a white frame (no local normalisation): a synthetic white and off frame make the image's flips ~1
        white = np.full_like(image[100:400, 50:600], 230)
        off = np.full_like(white, 10)
        norm, valid = normalise(image[100:400, 50:600], white, off)
        plain = find_edges(norm, valid, local=False)
        assert len(plain.x) > 1000
        _assert_same(plain, reference_find_edges(norm, valid, local=False))

"""Stripe decoding in one camera image: lit runs along each row, their sub-pixel centres and colours, linked into stripes."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .colours import ColourTable


@dataclass
class Stripes:
    """Every run of stripe light found in an image (one point each) and the segments they form.

    A run is a maximal stretch of lit pixels along a row; its centre is the intensity centroid (pixel i
    spans [i, i+1)).  Runs of one colour that touch from row to row form a segment: one observed stripe.
    """

    shape: tuple  # (rows, cols) of the image
    row: np.ndarray  # int row of each run
    start: np.ndarray  # first column of each run
    stop: np.ndarray  # one past its last column
    x: np.ndarray  # sub-pixel centre column
    colour: np.ndarray  # colour class (index into the table), -1 if unclassified
    segment: np.ndarray  # segment index of each run, -1 for runs in no segment
    seg_colour: np.ndarray
    seg_len: np.ndarray  # runs per segment (the paper's priority)
    seg_rows: np.ndarray  # (S, 2) first and last row of each segment

    @property
    def y(self) -> np.ndarray:
        return self.row + 0.5

    def _paint(self):
        """Flat pixel indices of every classified run's pixels, and which run each belongs to."""
        ok = np.flatnonzero(self.colour >= 0)
        length = (self.stop - self.start)[ok]
        first = np.zeros(len(ok), np.int64)
        if len(ok):
            np.cumsum(length[:-1], out=first[1:])
        base = self.row[ok].astype(np.int64) * self.shape[1] + self.start[ok]
        flat = np.arange(int(length.sum())) + np.repeat(base - first, length)
        return flat, np.repeat(ok, length)

    def camera2_images(self):
        """Both images camera II's check needs, painted in one pass: label_image() and centre_image()."""
        h, w = self.shape
        flat, run = self._paint()
        lab = np.zeros(h * w, np.int8)
        cen = np.full(h * w, np.nan, np.float32)
        lab[flat] = self.colour[run] + 1
        cen[flat] = self.x[run]
        return lab.reshape(h, w), cen.reshape(h, w)

    def centre_image(self) -> np.ndarray:
        """float32 image: on every pixel of a classified run, that run's sub-pixel centre column; NaN elsewhere."""
        return self.camera2_images()[1]

    def label_image(self) -> np.ndarray:
        """int8 image: colour class + 1 where a classified run lies, 0 elsewhere."""
        return self.camera2_images()[0]


def _window(width: int) -> int:
    # About two stripe pitches of the paper's pattern seen at the paper's magnification.
    k = int(round(31 * width / 1024))
    return max(7, k | 1)


def decode(image: np.ndarray, colours: ColourTable, window: int | None = None, min_contrast: int = 20,
           min_width: int = 2, max_width: int | None = None, min_rows: int = 8, tail: int = 1, link: bool = True) -> Stripes:
    """Find the stripes in an RGB uint8 image.

    A pixel is lit where its value (max of R, G, B) is above half-way between the local minimum and
    maximum along its row (a `window`-pixel neighbourhood), so ambient light and dark surfaces move the
    threshold with them.  A run's colour is the class of its mean colour (one decision per run, so noise
    inside a stripe cannot split it).  Segments shorter than `min_rows` runs are dropped.
    """
    h, w = image.shape[:2]
    k = window or _window(w)
    max_width = max_width or max(4, k)
    r, g, b = cv2.split(image)
    v = cv2.max(cv2.max(r, g), b)
    kern = np.ones((1, k), np.uint8)
    lo = cv2.erode(v, kern)
    hi = cv2.dilate(v, kern)
    # OpenCV's saturating uint8 arithmetic keeps this to a few fast passes over the image.
    mid = cv2.addWeighted(lo, 0.5, hi, 0.5, 0.0)
    lit8 = cv2.bitwise_and(cv2.compare(v, mid, cv2.CMP_GT),
                           cv2.compare(cv2.subtract(hi, lo), min_contrast, cv2.CMP_GE))
    pad = np.zeros((h, w + 2), np.uint8)
    pad[:, 1:-1] = lit8
    edge = cv2.compare(pad[:, 1:], pad[:, :-1], cv2.CMP_NE)  # (h, w+1): a run starts or ends here
    pts = cv2.findNonZero(edge)
    if pts is None:
        pts = np.zeros((0, 1, 2), np.int32)
    pts = pts.reshape(-1, 2)
    # Row-major order: in every row the edges alternate start, stop, start, stop.
    rs, cs, ce = pts[0::2, 1], pts[0::2, 0], pts[1::2, 0]
    width = ce - cs
    # Runs cut by the image border have a biased centre: drop them.
    keep = (width >= min_width) & (width <= max_width) & (cs > 0) & (ce < w)
    rs, cs, ce = rs[keep], cs[keep], ce[keep]
    n = len(rs)
    if n == 0:
        z = np.zeros(0, int)
        return Stripes((h, w), z, z, z, np.zeros(0), z, z, z, z, np.zeros((0, 2), int))
    # Gather only the pixels of the runs (a fraction of the image) and sum them run by run.
    # The centroid window is the run plus `tail` pixels each side: the stripe's tails below the
    # half-way threshold count too, which keeps narrow stripes from locking onto pixel positions.
    ws, we = np.maximum(cs - tail, 0), np.minimum(ce + tail, w)
    # Row sums over [ws, we) from integral images (OpenCV's are fast) of the weight (value above the
    # local minimum) and of weight x column centre: four look-ups per run instead of touching each of
    # its pixels.  The weights are small integers, so both sums are exact.
    wimg = cv2.subtract(v, lo)
    ramp = np.broadcast_to(np.arange(w, dtype=np.float32) + 0.5, (h, w))
    i_w = cv2.integral(wimg, sdepth=cv2.CV_32S).ravel()
    i_wx = cv2.integral(cv2.multiply(wimg, ramp, dtype=cv2.CV_32F), sdepth=cv2.CV_64F).ravel()
    top = rs.astype(np.int64) * (w + 1)
    bot = top + (w + 1)

    def row_sum(img):
        return (img[bot + we] - img[bot + ws]) - (img[top + we] - img[top + ws])

    sw = row_sum(i_w).astype(np.float64)
    swx = row_sum(i_wx)
    # The run's colour from its three middle pixels: the brightest, least mixed part of the stripe.
    mid = rs.astype(np.int64) * w + (cs + ce) // 2
    left = np.maximum(mid - 1, rs * w + cs)
    right = np.minimum(mid + 1, rs * w + ce - 1)
    mean_rgb = np.empty((n, 3), np.int32)
    for k, ch in enumerate((r, g, b)):
        f = ch.ravel()
        mean_rgb[:, k] = f[left].astype(np.int32) + f[mid] + f[right]
    mean_rgb //= 3
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.where(sw > 0, swx / sw, (cs + ce) / 2.0)
    colour = colours.classify_rgb_fast(mean_rgb).astype(int)
    if link:
        segment, seg_colour, seg_len, seg_rows = link_runs(rs, cs, ce, x, colour, h, w, min_rows)
    else:  # runs only (camera II's check needs no segments)
        z = np.zeros(0, int)
        segment, seg_colour, seg_len, seg_rows = np.full(n, -1), z, z, np.zeros((0, 2), int)
    return Stripes((h, w), rs, cs, ce, x, colour, segment, seg_colour, seg_len, seg_rows)


def link_runs(rs, cs, ce, x, colour, h, w, min_rows):
    """Chain runs into segments: each run continues the nearest overlapping run of its colour one row up.

    A run claimed by two runs below (a fork, where two stripes touch) keeps only the nearer one, and a
    sideways jump of the centre breaks the chain, so a segment rarely carries two stripes past a junction.  Chains are labelled by pointer doubling.
    """
    n = len(rs)
    valid = np.flatnonzero(colour >= 0)
    segment = np.full(n, -1)
    if len(valid) == 0:
        z = np.zeros(0, int)
        return segment, z, z, np.zeros((0, 2), int)
    # Runs arrive in (row, x) order; a stable (radix) sort by colour makes (colour, row, x) order.
    order = valid[np.argsort(colour[valid].astype(np.int8), kind="stable")]
    grp = colour[order].astype(np.int64) * (h + 1) + rs[order]
    x_sorted = x[order]
    key = grp * (w + 1) + x_sorted
    pos = np.searchsorted(key, key - (w + 1))  # where each run's x falls in the row above
    nv = len(order)
    best = np.full(nv, -1)
    bestd = np.full(nv, np.inf)
    cs_o, ce_o, x_o = cs[order], ce[order], x_sorted
    wd_o = ce_o - cs_o
    for cand in (pos - 1, pos):
        c = np.clip(cand, 0, nv - 1)
        ok = (cand >= 0) & (cand < nv) & (grp[c] == grp - 1)
        ok &= (cs_o[c] < ce_o) & (cs_o < ce_o[c])  # the two runs overlap: they touch
        d = np.abs(x_o[c] - x_o)
        # ... and the centre moves less than ~half a stripe width: a sideways jump is a kink where two
        # stripes of one colour meet at an occlusion, not one stripe going on.
        ok &= d <= np.maximum(1.5, 0.6 * np.minimum(wd_o[c], wd_o))
        better = ok & (d < bestd)
        best = np.where(better, c, best)
        bestd = np.where(better, d, bestd)
    # Forks: in this order the runs claiming one predecessor are neighbours (nearest-neighbour maps of
    # sorted rows are monotone); of two claimants only the nearer keeps the link.
    same = (best[1:] == best[:-1]) & (best[1:] >= 0)
    drop_first = same & (bestd[1:] < bestd[:-1])
    drop_second = same & ~drop_first
    best[:-1][drop_first] = -1
    best[1:][drop_second] = -1
    lab = np.where(best >= 0, best, np.arange(nv))
    for _ in range(12):  # pointer doubling: chains are at most h long, 2**12 > 4096 rows
        nxt = lab[lab]
        if np.array_equal(nxt, lab):
            break
        lab = nxt
    counts_all = np.bincount(lab, minlength=nv)
    good_root = counts_all >= min_rows
    roots = np.flatnonzero(good_root)
    remap = np.full(nv, -1)
    remap[roots] = np.arange(len(roots))
    segment[order] = remap[lab]
    seg_colour = colour[order[roots]]
    seg_len = counts_all[roots]
    ns = len(roots)
    seg_rows = np.zeros((ns, 2), int)
    # A chain's root is its top run; its bottom run is the last of its runs in row order.
    seg_rows[:, 0] = rs[order[roots]]
    idx = np.flatnonzero(segment >= 0)
    sk = segment[idx].astype(np.uint16) if ns < 65535 else segment[idx]
    o = idx[np.argsort(sk, kind="stable")]
    seg_rows[:, 1] = rs[o[np.cumsum(seg_len) - 1]]
    return segment, seg_colour, seg_len, seg_rows

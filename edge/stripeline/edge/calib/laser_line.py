"""The laser line's centre on a calibration plate: from an on/off difference, or directly (grey or red in colour)."""

from __future__ import annotations

import cv2
import numpy as np

# Width of the structuring element that removes the board's print (squares, markers) but not the line.
TOPHAT_PX = 21


def laser_signal(on: np.ndarray, off: np.ndarray | None = None, albedo: np.ndarray | None = None) -> np.ndarray:
    """A float image in which the laser is bright and the board is (nearly) zero.

    With a laser-off image of the same pose the difference is exact (red channel for colour). Without
    one, colour images use the red excess over green and blue, which the neutral print does not have.
    Greyscale images without one need the print's expected albedo (board_view.board_albedo): black and
    white areas each get their own smooth background, and the edges between them are left out; without
    it a white top-hat keeps whatever is narrower than TOPHAT_PX (the line, but also corner tips).
    """
    on = on.astype(np.float32)
    if off is not None:
        off = off.astype(np.float32)
        if off.shape != on.shape:
            raise ValueError(f"laser-off image is {off.shape[1]}x{off.shape[0]}, the laser-on one "
                             f"{on.shape[1]}x{on.shape[0]}")
        diff = on - off
        return np.clip(diff[:, :, 2] if diff.ndim == 3 else diff, 0, None)
    if on.ndim == 3:
        b, g, r = on[:, :, 0], on[:, :, 1], on[:, :, 2]
        return np.clip(r - np.maximum(g, b), 0, None)
    if albedo is not None:
        return _print_removed(on, albedo)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (TOPHAT_PX, TOPHAT_PX))
    return cv2.morphologyEx(on, cv2.MORPH_TOPHAT, kernel)


def _print_removed(grey: np.ndarray, albedo: np.ndarray, sigma: float = 6.0) -> np.ndarray:
    """grey minus the local level of its own print class (black or white), zero on edges and off the board."""
    a = cv2.GaussianBlur(np.nan_to_num(albedo, nan=0.5), (0, 0), 1.0)
    a[np.isnan(albedo)] = 0.5
    out = np.zeros_like(grey)
    for cls in (a < 0.12, a > 0.88):
        mask = cls.copy()
        for _ in range(2):
            # Normalised convolution: the mean of this class's pixels nearby; the second pass leaves out
            # the laser pixels the first one found, so the line does not raise its own background.
            m = mask.astype(np.float32)
            level = cv2.GaussianBlur(grey * m, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(m, (0, 0), sigma), 1e-6)
            resid = grey - level
            spread = 1.4826 * float(np.median(np.abs(resid[cls]))) if np.any(cls) else 0.0
            mask = cls & (resid < 3 * spread + 1.0)
        out = np.where(cls, resid, out)
    return np.clip(out, 0, None)


def line_centres(signal: np.ndarray, mask: np.ndarray | None = None, *, min_peak: float | None = None,
                 half_window: int = 6, smooth: float = 2.0) -> np.ndarray:
    """Sub-pixel centres (M, 2) of a roughly straight line: one per column (or row, if the line is steep).

    Per scan line: the maximum of the smoothed signal, then the centre of mass of the smoothed signal
    above half of that peak within +-half_window (robust to a saturated, flat-topped line). Smoothing
    (sigma `smooth` px) matters on real images: laser speckle makes the raw profile ragged.
    """
    sig = cv2.GaussianBlur(signal.astype(np.float32), (0, 0), smooth)
    if mask is not None:
        sig = np.where(mask, sig, 0.0)
    strong = sig > 0.5 * float(sig.max()) if sig.max() > 0 else np.zeros(sig.shape, bool)
    ys, xs = np.nonzero(strong)
    if len(xs) < 5:
        return np.empty((0, 2))
    steep = np.ptp(ys) > np.ptp(xs)  # scan rows for a steep line, columns for a flat one
    work = sig.T if steep else sig  # line runs along axis 1 of `work`
    noise = float(np.median(np.abs(sig[sig > 0]))) if np.any(sig > 0) else 0.0
    floor = min_peak if min_peak is not None else max(6.0 * noise, 0.15 * float(np.percentile(work.max(axis=0), 95)))
    peak_row = np.argmax(work, axis=0)
    peak = work[peak_row, np.arange(work.shape[1])]
    cols = np.nonzero(peak > floor)[0]
    if len(cols) == 0:
        return np.empty((0, 2))
    offsets = np.arange(-half_window, half_window + 1)
    rows = peak_row[cols][:, None] + offsets[None, :]
    inside = (rows >= 0) & (rows < work.shape[0])
    vals = np.where(inside, work[np.clip(rows, 0, work.shape[0] - 1), cols[:, None]], 0.0)
    top = vals.max(axis=1, keepdims=True)
    weights = np.clip(vals - 0.5 * top, 0, None)
    # Keep only the contiguous run around the peak: a second bright thing in the window must not pull.
    centre_idx = half_window
    run = np.ones_like(weights, dtype=bool)
    for side in (1, -1):
        alive = np.ones(len(cols), dtype=bool)
        for k in range(1, half_window + 1):
            idx = centre_idx + side * k
            alive &= weights[:, idx] > 0
            run[:, idx] = alive
    weights = np.where(run, weights, 0.0)
    total = weights.sum(axis=1)
    good = total > 0
    centre = peak_row[cols] + (weights @ offsets) / np.where(good, total, 1.0)
    along, across = cols[good].astype(np.float64), centre[good]
    return np.column_stack([across, along]) if steep else np.column_stack([along, across])

"""Sub-pixel laser-stripe peak per image column: coarse block search, narrow window, CoG + Gaussian refinement.

Speed comes from touching the full frame once: a max over blocks of 4 rows (one SIMD pass, numpy's
fastest reduction on a C-ordered image). Everything after works on a few rows per column gathered with
cv2.remap (nearest), which is several times cheaper than numpy fancy indexing. Whole-column centre of
gravity reads and multiplies every pixel in float and runs about 3x slower. The same rules run in C
(_peaks.c, one streaming pass) when it builds: numpy's per-call cost caps this file's path below the
10,000 profiles/s a 752x480 profiler needs on one core.

Acceptance adapts to the camera: each frame's noise is measured on the frame itself (`frame_noise`: the
robust spread of differences between neighbouring rows, sampled across the frame, which cancels ambient
light, its gradient and column fixed-pattern offsets), and a column's peak is accepted when its contrast
reaches `snr` times that noise (never below the `min_level` floor) and its width is a laser's: wider than
`min_sigma_px` (a lone noisy pixel is narrower) and narrower than `max_sigma_px` (a smeared reflection).
`continuity_filter` then drops detections isolated along the profile.

Result per column: the stripe centre in pixel coordinates (pixel centres at integers, OpenCV's
convention) or NaN, and a quality score in [0, 1] (0 = rejected: below the frame's noise, too narrow or
too wide, or a second stripe nearly as bright, i.e. a reflection); it grows with the contrast over the
frame's acceptance level (full at 4x) and falls with a rival stripe's share.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import cv2
import numpy as np

BLOCK = 4  # rows per coarse block (the stripe peaks inside one); small blocks keep the gathers short


@dataclass(frozen=True)
class PeakParams:
    """Extraction settings. Grey levels are in 8-bit units; 16-bit frames scale them by 257."""

    # Least peak height above the local background: `snr` times the frame's own noise (frame_noise), and
    # never below the floor `min_level` (a noise-free frame has noise 0, quantisation still counts).
    snr: float = 6.0
    min_level: float = 6.0
    min_sigma_px: float = 0.5  # stripe narrower than this (log-parabola sigma): one noisy pixel, not a laser
    # CoG window: peak row +- half_window. 4, not 3: on a top facing the light the stripe is up to 3x wider
    # than on the belt and speckled, and a +-3 window fitted a speckle grain inside it (issue 10: envelope
    # scenes with such tops measured 0.2-0.3 mm high; +-5 and more take in a reflection lying beside the stripe)
    half_window: int = 4
    max_sigma_px: float = 3.0  # stripe wider than this (log-parabola sigma) is rejected: a smeared reflection
    # rows beyond the window still counted as the stripe itself when looking for a rival (a wide stripe's
    # tails and speckle are not a second stripe)
    rival_guard_px: int = 4
    reflection_ratio: float = 0.6  # a second stripe brighter than this share of the first: a double stripe
    # What a double stripe gives: "reject" (the column is dropped, e.g. shiny parts with reflections), or
    # the stripe at the lower or higher row when both are clean stripes: on a rig where the stripe moves
    # to lower rows as height grows, "lower_row" keeps a part's rim where perspective lays the belt's
    # stripe into the same columns (ScanBuilder picks the side from the calibration).
    double: str = "reject"
    # Gaussian refinement where the stripe is narrow (sigma up to this, px): three samples then carry its
    # shape exactly; wider (speckled, defocused) stripes are better served by the window's CoG.
    gauss_max_sigma_px: float = 1.6
    # Side stripes (issue 10), off by default: a dimmer clean stripe on the `double` side (its share of the
    # brighter one at most reflection_ratio, at least side_min_gap_px rows from it) replaces the column's
    # stripe when it continues the stripe of a column within side_support_cols on either side (centres within
    # side_support_px). What it recovers: a dark top's stripe beside the belt's beyond the top's shadowed rim
    # (the belt's is kept today and the rim's cells are lost). Continuity tells it from a noise maximum (those
    # pass the contrast and width tests as often: 28k such columns on the 30 envelope seeds against 3k rims);
    # the gap from a mirror's stripe landing beside the direct one (envelope seed 1). Not a default: most of the
    # rim stripes it recovers are the part of the sheet that still hits the top, triangulated 0.5-1.1 mm high
    # (docs/laser.md, "Side stripes"). 0 columns: off. Only with double = lower_row / higher_row.
    side_support_cols: int = 0
    side_support_px: float = 2.0
    side_min_gap_px: float = 16.0


_NOTED = []


def _note_fallback(why: str) -> None:
    """Say once per process that extraction runs on numpy, and why (no silent slow path)."""
    if not _NOTED:
        _NOTED.append(why)
        print(f"stripeline: C peak kernel unavailable ({why}); extracting peaks with numpy (slower)", file=sys.stderr)


class PeakExtractor:
    """Extraction for one frame shape, with index arrays prepared once.

    `extractor(frame)` does one frame; `extractor.batch(frames)` does a stack (N, H, W) in one go, which
    spreads numpy's per-call overhead over many frames (replay and benchmarks use it; a live daemon
    calls it per frame and is still well over the camera rate). backend: "native" (the C twin in
    _peaks.c, same rules, built by native.py), "numpy", or "auto" (native when it builds). An extractor
    owns work buffers: one per thread.
    """

    def __init__(self, shape: tuple[int, int], dtype=np.uint8, params: PeakParams = PeakParams(),
                 backend: str = "auto") -> None:
        height, width = int(shape[0]), int(shape[1])
        self.params = params
        self.shape = (height, width)
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.uint8, np.uint16):
            raise ValueError(f"peak extraction takes 8- or 16-bit images, got {self.dtype}")
        k = int(params.half_window)
        if not 1 <= k <= 3 * BLOCK:
            raise ValueError(f"half_window must be 1..{3 * BLOCK}, got {k}")
        if height < 2 * k + 3 or height < BLOCK:
            raise ValueError(f"image of {height} rows is too short for a window of +-{k}")
        self.k = k
        self.scale = 257.0 if self.dtype == np.uint16 else 1.0
        self.saturation = 65535 if self.dtype == np.uint16 else 255
        self.n_full = height // BLOCK
        self.n_blocks = self.n_full + (1 if height % BLOCK else 0)
        # cv2.remap addresses rows with 16-bit fixed point internally: keep a stacked batch below 32k rows.
        g = int(params.rival_guard_px)
        if not 0 <= g <= 4 * BLOCK:
            raise ValueError(f"rival_guard_px must be 0..{4 * BLOCK}, got {g}")
        self.guard = g
        reach = 2 * (k + g)  # rows round the peak where a rival is the stripe itself
        self.span_blocks = reach // BLOCK + 2 if reach % BLOCK else reach // BLOCK + 1
        self.max_batch = max(1, min(32000 // height, 32000 // width))
        self._prepared = {}
        if params.double not in ("reject", "lower_row", "higher_row"):
            raise ValueError(f"PeakParams.double must be reject, lower_row or higher_row, got {params.double!r}")
        n_side = params.side_support_cols
        if isinstance(n_side, bool) or not isinstance(n_side, (int, np.integer)) or not 0 <= n_side <= 64:
            raise ValueError(f"PeakParams.side_support_cols must be a whole number 0..64, got {n_side!r}")
        for name in ("side_support_px", "side_min_gap_px"):
            value = getattr(params, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
                    or not np.isfinite(value) or not 0 <= value <= 1000:
                raise ValueError(f"PeakParams.{name} must be a number of pixels 0..1000, got {value!r}")
        self.side = int(n_side) if params.double != "reject" else 0
        if backend not in ("auto", "native", "numpy"):
            raise ValueError(f"backend must be auto, native or numpy, got {backend!r}")
        self.native = None
        if backend != "numpy":
            from . import native

            lib, why = native.load()
            if lib is None and backend == "native":
                raise RuntimeError(f"C peak kernel unavailable: {why}")
            if lib is None:
                _note_fallback(why)
            else:
                self.native = native.NativePeaks(lib, self.shape, self.dtype, params, self.saturation, self.scale,
                                                 noise_rows=noise_rows(height))
        self.backend = "native" if self.native is not None else "numpy"

    def _arrays(self, n: int):
        """Index arrays for a batch of n frames (cached per n: replay uses one or two batch sizes)."""
        if n not in self._prepared:
            height, width = self.shape
            k = self.k
            idx = np.uint8 if self.n_blocks < 256 else np.uint16
            cols = np.arange(width, dtype=np.float32)
            frame_row0 = (np.arange(n, dtype=np.float32) * height)[:, None]  # first row of each frame in the stack
            self._prepared[n] = dict(
                block_index=np.arange(self.n_blocks - 1, -1, -1, dtype=idx)[None, :, None],
                scratch=np.empty((n, self.n_blocks, width), dtype=idx),
                row_in_block=np.arange(BLOCK, dtype=self.dtype)[:, None, None],
                row_in_block_rev=np.arange(BLOCK - 1, -1, -1, dtype=self.dtype)[:, None, None],
                map_x_block=np.ascontiguousarray(np.broadcast_to(cols, (BLOCK, n, width))).reshape(BLOCK, n * width),
                map_x_window=np.ascontiguousarray(np.broadcast_to(cols, (2 * k + 1, n, width))).reshape(2 * k + 1, n * width),
                block_offsets=(np.arange(BLOCK, dtype=np.float32)[:, None, None] + frame_row0[None]),
                window_offsets=np.arange(-k, k + 1, dtype=np.float32),
                run_offsets=np.arange(2 * k + 1, dtype=np.float32),
                run_index=np.arange(2 * k + 1, dtype=self.dtype)[:, None, None],
                map_x_run=np.ascontiguousarray(np.broadcast_to(cols, (2 * k + 1, n, width))).reshape(2 * k + 1, n * width),
                frame_row0=frame_row0,
                flat_base=(np.arange(n)[:, None] * (self.n_blocks * width) + np.arange(width)[None, :]),
            )
        return self._prepared[n]

    def __call__(self, image: np.ndarray):
        """(position float32 (width,), quality float32 (width,)) for one frame; NaN position = rejected."""
        position, quality = self.batch(np.asarray(image)[None])
        return position[0], quality[0]

    def batch(self, frames: np.ndarray, *, levels: np.ndarray | None = None):
        """Frames (N, H, W) -> (position (N, W), quality (N, W)) float32. levels: each frame's least accepted
        contrast in grey units (default: measured on the frame, `levels()`)."""
        frames = np.asarray(frames)
        if frames.ndim != 3 or frames.shape[1:] != self.shape or frames.dtype != self.dtype:
            raise ValueError(f"frames of shape {frames.shape} {frames.dtype} given to an extractor for "
                             f"{self.shape} {self.dtype}")
        if not frames.flags.c_contiguous:
            frames = np.ascontiguousarray(frames)
        if levels is not None:
            levels = np.asarray(levels, dtype=np.float32)
            if levels.shape != (len(frames),) or not np.isfinite(levels).all() or (levels < 0).any():
                raise ValueError(f"levels: one finite level >= 0 per frame, got shape {levels.shape} for {len(frames)} frames")
        if self.native is not None:
            return self.native.batch(frames, levels)   # levels None: measured in C (numpy's frame_noise cost a third)
        if len(frames) > self.max_batch:
            parts = [self.batch(frames[i:i + self.max_batch], levels=None if levels is None else levels[i:i + self.max_batch])
                     for i in range(0, len(frames), self.max_batch)]
            return np.concatenate([a for a, _ in parts]), np.concatenate([b for _, b in parts])
        return self._extract(frames, levels)

    def levels(self, frames: np.ndarray) -> np.ndarray:
        """Per frame: the least contrast accepted, in the frames' grey units (snr x noise, floor min_level)."""
        p = self.params
        return np.maximum(p.min_level * self.scale, p.snr * frame_noise(frames)).astype(np.float32)

    def _extract(self, frames: np.ndarray, levels: np.ndarray | None = None):
        n = len(frames)
        height, width = self.shape
        k, p = self.k, self.params
        a = self._arrays(n)
        stacked = frames.reshape(n * height, width)  # one 2-D image for cv2.remap

        # 1. coarse: max of each block of BLOCK rows (the one full pass), then the block of the column max.
        blocks = frames[:, : self.n_full * BLOCK].reshape(n, self.n_full, BLOCK, width).max(axis=2)
        if self.n_blocks > self.n_full:
            blocks = np.concatenate([blocks, frames[:, self.n_full * BLOCK:].max(axis=1, keepdims=True)], axis=1)
        peak_value = blocks.max(axis=1)  # (n, W)
        scratch = a["scratch"]
        np.equal(blocks, peak_value[:, None], out=scratch, casting="unsafe")
        # first block holding the maximum (as the C twin): the largest reversed index
        np.multiply(scratch, a["block_index"], out=scratch)
        best_block = (self.n_blocks - 1) - scratch.max(axis=1).astype(np.int32)

        # 2. the exact peak row inside that block (rows gathered with remap: x = column, y = stacked row).
        block_rows = (best_block * BLOCK).astype(np.float32) + a["block_offsets"]  # (BLOCK, n, W)
        if height % BLOCK:  # a short last block must not read the next frame's first rows
            np.minimum(block_rows, a["frame_row0"] + (height - 1), out=block_rows)
        inside = cv2.remap(stacked, a["map_x_block"], block_rows.reshape(BLOCK, n * width), cv2.INTER_NEAREST)
        # The middle of the rows equal to the maximum (a saturated run): its first row and the end of the
        # unbroken run from there (at most 2k rows on). A bright top's clipped stripe runs over 6-9 rows, across
        # blocks; the middle of its first block's share put the window 0.5-1.1 px off-centre, towards lower
        # rows (issue 10: bright tops read 0.14-0.3 mm low).
        hits = (inside.reshape(BLOCK, n, width) == peak_value).view(np.uint8)
        first = (BLOCK - 1) - (hits * a["row_in_block_rev"]).max(axis=0).astype(np.int32)
        first_row = best_block * BLOCK + first
        run_rows = np.minimum(first_row.astype(np.float32) + a["frame_row0"] + a["run_offsets"][:, None, None],
                              a["frame_row0"] + (height - 1))
        run = cv2.remap(stacked, a["map_x_run"], run_rows.reshape(2 * k + 1, n * width), cv2.INTER_NEAREST)
        run_hits = (run.reshape(2 * k + 1, n, width) == peak_value).view(np.uint8)
        run = _run(run_hits.astype(bool))
        last_row = np.minimum(first_row + (run * a["run_index"]).max(axis=0).astype(np.int32), height - 1)
        peak_row = (first_row + last_row) // 2
        np.maximum(peak_row, k, out=peak_row)
        np.minimum(peak_row, height - 1 - k, out=peak_row)

        # 3. window of 2k+1 rows round the peak.
        offsets = a["window_offsets"]
        win_rows = (peak_row.astype(np.float32) + a["frame_row0"]) + offsets[:, None, None]
        window = cv2.remap(stacked, a["map_x_window"], win_rows.reshape(2 * k + 1, n * width), cv2.INTER_NEAREST)
        window = window.astype(np.float32).reshape(2 * k + 1, n * width)
        # 4. the brightest competitor outside the window (reflections), then the fit (shared with the ROI's windows)
        rivals = blocks.copy()
        flat = rivals.reshape(-1)
        base = a["flat_base"]
        # The window spans at most span_blocks blocks: blank them all, leaving the other stripes.
        first_block = np.maximum(peak_row - k - self.guard, 0) // BLOCK
        last_block = np.minimum((peak_row + k + self.guard) // BLOCK, self.n_blocks - 1)
        for j in range(self.span_blocks):
            flat[base + np.minimum(first_block + j, last_block) * width] = 0
        levels = self.levels(frames) if levels is None else levels
        position, quality, side, side_quality = self._fit(
            frames, window, peak_row.reshape(-1), peak_value.reshape(-1).astype(np.float32),
            rivals.max(axis=1).reshape(-1).astype(np.float32), np.repeat(levels, width),
            lambda at: (at // width, at % width, rivals[at // width, :, at % width].argmax(axis=1)), levels)
        shape = (n, width)
        return self.side_supported(position.reshape(shape), quality.reshape(shape), side.reshape(shape),
                                   side_quality.reshape(shape))

    def side_supported(self, position, quality, side, side_quality):
        """Frames' (N, W) results with each column's side stripe (side, side_quality; NaN: none) taken where it
        continues a stripe of a column within side_support_cols (centres within side_support_px); new arrays.

        The neighbours' own stripes (`position`, before this) are the evidence: the columns' order is moot."""
        n_side = self.side
        if not n_side or not np.isfinite(side).any():
            return position, quality
        width = position.shape[1]
        tol = np.float32(self.params.side_support_px)
        pad = np.full((position.shape[0], n_side), np.nan, np.float32)
        padded = np.concatenate([pad, position, pad], axis=1)
        supported = np.zeros(position.shape, bool)
        with np.errstate(invalid="ignore"):
            for d in range(1, n_side + 1):
                for at in (n_side - d, n_side + d):
                    supported |= np.abs(padded[:, at:at + width] - side) <= tol
        return (np.where(supported, side, position).astype(np.float32),
                np.where(supported, side_quality, quality).astype(np.float32))

    def windows(self, frame: np.ndarray, first: np.ndarray, last: np.ndarray, cols: np.ndarray, level: float):
        """numpy twin of _peaks.c's window search: (position, quality, side, side quality) of columns `cols` of one
        frame (side: the dimmer stripe on the double side, for side_supported; NaN none), column c
        searched only in its blocks first[c]..last[c] (inclusive, BLOCK rows each) with the full search's
        rules: the window's maximum, the middle of its first row and the end of the unbroken equal run (<= 2k
        on), a rival only from the window, the fit on the frame's own rows. `level`: the least accepted contrast (grey units)."""
        height, k = self.shape[0], self.k
        cols = np.asarray(cols, dtype=np.intp)
        f, l = first[cols].astype(np.int64), last[cols].astype(np.int64)
        r0, r1 = int(f.min()) * BLOCK, min(height, (int(l.max()) + 1) * BLOCK)
        rows = np.arange(r0, r1)
        band = frame[r0:r1][:, cols]
        rb = (rows // BLOCK)[:, None]
        inside = (rb >= f) & (rb <= l)
        values = np.where(inside, band, 0)
        peak_value = values.max(axis=0)
        top = np.where(peak_value > 0, values.argmax(axis=0) + r0, f * BLOCK)   # C: no rise above 0, the window's top
        # the end of the unbroken run of equal rows from the first (at most 2k on, in the window)
        same = (values == peak_value) & inside & (rows[:, None] >= top) & (rows[:, None] <= top + 2 * k)
        run = _run(same | (rows[:, None] < top)) & (rows[:, None] >= top)
        bottom = np.where(run, rows[:, None], top).max(axis=0)
        peak_row = np.clip((top + bottom) // 2, k, height - 1 - k)
        g0, g1 = np.maximum(peak_row - k - self.guard, 0) // BLOCK, (peak_row + k + self.guard) // BLOCK
        rivals = np.where(inside & ((rb < g0) | (rb > g1)), band, 0)
        rival_row = rivals.argmax(axis=0) + r0
        window = frame[peak_row[None, :] + np.arange(-k, k + 1)[:, None], cols[None, :]].astype(np.float32)
        at_top = window.max(axis=0)   # the window's own maximum (the C kernel's contrast; the same where the peak is in it)
        levels = np.full(1, level, np.float32)
        return self._fit(frame[None], window, peak_row, at_top, rivals.max(axis=0).astype(np.float32),
                         np.full(len(cols), level, np.float32),
                         lambda at: (np.zeros(len(at), np.intp), cols[at], rival_row[at] // BLOCK), levels)

    def _fit(self, frames, window, peak_row, peak_value, rival, min_level, rival_block, levels):
        """Windows (2k+1, M) float32 round the peak rows (M,) of M places in `frames`, each place's maximum, its
        brightest rival outside the window and its acceptance level -> (position, quality, side, side quality)
        (M,): the CoG / log-parabola centre, contrast, width and reflection rules; side: a clean dimmer rival on
        the double side (NaN: none), for side_supported. rival_block(places) -> (frame, column, the rival's
        block) of those places, for the double stripes and side rivals (few); levels: per frame."""
        k, p = self.k, self.params
        offsets = np.arange(-k, k + 1, dtype=np.float32)
        # Local background (ambient light): the darker end of the window; min grey level above it.
        background = np.minimum(window[0], window[-1])
        signal = window - background
        np.maximum(signal, 0.0, out=signal)
        total = signal.sum(axis=0)
        contrast = peak_value - background
        with np.errstate(invalid="ignore", divide="ignore"):
            cog = (offsets @ signal) / total
            sigma2 = ((offsets * offsets) @ signal) / total - cog * cog
            # Gaussian refinement: three-point log-parabola on the peak and its neighbours, exact for a
            # Gaussian stripe; the CoG stands in where the three samples cannot carry it (saturation, zeros).
            logs = np.log(np.maximum(signal[k - 1:k + 2], 1e-3))
            denom = logs[0] - 2.0 * logs[1] + logs[2]
            gauss = 0.5 * (logs[0] - logs[2]) / denom
            # (the window's centre unsaturated, as the C twin: at the frame's edge the window is clipped off the peak)
            use_gauss = (denom < 0) & (np.abs(gauss) <= 1.0) & (window[k] < self.saturation) \
                & (signal[k - 1] > 0) & (signal[k + 1] > 0) & (sigma2 <= p.gauss_max_sigma_px ** 2)
            offset = np.where(use_gauss, gauss, cog)

            ratio = (rival - background) / contrast
            # Width: a log-parabola's own sigma (-1/denom) sees a stripe wider than the window; where
            # the three samples do not make a parabola (flat top), the window's second moment.
            # (on the raw grey levels: subtracting a background taken inside a wide stripe would narrow it)
            raw = np.log(np.maximum(window[k - 1:k + 2], 1.0))
            raw_denom = raw[0] - 2.0 * raw[1] + raw[2]
            width2 = np.where(raw_denom < 0, -1.0 / raw_denom, sigma2)
            clean = (contrast >= min_level) & (width2 <= p.max_sigma_px ** 2) & ~_too_narrow(signal[k - 1:k + 2], p)
            valid = clean & (ratio <= p.reflection_ratio)
            quality = (1.0 - np.maximum(ratio, 0.0)) * np.minimum(contrast / (4.0 * min_level), 1.0)
        position = peak_row + offset
        side = np.full(len(position), np.nan, np.float32)
        side_quality = np.zeros(len(position), np.float32)
        if p.double != "reject":
            double = np.flatnonzero(clean & (ratio > p.reflection_ratio))
            # one clean stripe and a rival over the acceptance level: a dimmer stripe, a side stripe if on the side
            dim = np.flatnonzero(valid & (rival - background >= min_level)) if self.side else double[:0]
            places = np.concatenate([double, dim])
            if len(places):
                # The rival stripe's block, then its centre by plain fancy indexing (few columns).
                f_idx, c_idx, block = rival_block(places)
                other, other_ok, other_contrast = self._centre(frames, f_idx, c_idx, block, levels)
                here = position[places]
                take_other = ((other < here) if p.double == "lower_row" else (other > here)) & other_ok
                # a double (or side) stripe is never as trustworthy as a single one
                strength = 0.5 * np.minimum(other_contrast / (4.0 * min_level[places]), 1.0)
                nd = len(double)
                position[double] = np.where(take_other[:nd], other[:nd], here[:nd])
                quality[double] = np.where(take_other[:nd], strength[:nd],
                                           0.5 * np.minimum(contrast[double] / (4.0 * min_level[double]), 1.0))
                valid[double] = True
                away = take_other[nd:] & (np.abs(other[nd:] - here[nd:]) >= p.side_min_gap_px)
                side[dim] = np.where(away, other[nd:], np.nan)
                side_quality[dim] = np.where(away, strength[nd:], 0.0)
        quality = np.where(valid, quality, 0.0).astype(np.float32)
        position = np.where(valid, position, np.nan).astype(np.float32)
        return position, quality, side, side_quality

    def _centre(self, frames: np.ndarray, f_idx: np.ndarray, c_idx: np.ndarray, block: np.ndarray, levels: np.ndarray):
        """Stripe centre (CoG + Gaussian) in given (frame, column, block) places: (position, clean, contrast)."""
        height = self.shape[0]
        k, p = self.k, self.params
        rows = np.minimum(block[:, None] * BLOCK + np.arange(BLOCK)[None, :], height - 1)
        inside = frames[f_idx[:, None], rows, c_idx[:, None]]
        peak = np.clip(rows[np.arange(len(rows)), inside.argmax(axis=1)], k, height - 1 - k)
        win = frames[f_idx[:, None], peak[:, None] + np.arange(-k, k + 1)[None, :], c_idx[:, None]].astype(np.float32)
        background = np.minimum(win[:, 0], win[:, -1])
        signal = np.maximum(win - background[:, None], 0.0)
        offsets = np.arange(-k, k + 1, dtype=np.float32)
        total = signal.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            cog = (signal @ offsets) / total
            sigma2 = (signal @ (offsets * offsets)) / total - cog * cog
            logs = np.log(np.maximum(signal[:, k - 1:k + 2], 1e-3))
            denom = logs[:, 0] - 2.0 * logs[:, 1] + logs[:, 2]
            gauss = 0.5 * (logs[:, 0] - logs[:, 2]) / denom
            use_gauss = (denom < 0) & (np.abs(gauss) <= 1.0) & (signal[:, k - 1] > 0) & (signal[:, k + 1] > 0) \
                & (win[:, k] < self.saturation) & (sigma2 <= p.gauss_max_sigma_px ** 2)
        contrast = win.max(axis=1) - background
        with np.errstate(invalid="ignore", divide="ignore"):
            raw = np.log(np.maximum(win[:, k - 1:k + 2], 1.0))
            raw_denom = raw[:, 0] - 2.0 * raw[:, 1] + raw[:, 2]
            width2 = np.where(raw_denom < 0, -1.0 / raw_denom, sigma2)
        level = levels[f_idx]
        clean = (contrast >= level) & (width2 <= p.max_sigma_px ** 2) & ~_too_narrow(signal[:, k - 1:k + 2].T, p)
        return peak + np.where(use_gauss, gauss, cog), clean, contrast


NOISE_ROW_PAIRS = 4  # pairs of neighbouring rows, spread down the frame, whose differences measure its noise


def noise_rows(height: int) -> np.ndarray:
    """The first rows of frame_noise's NOISE_ROW_PAIRS pairs in a frame of `height` rows (the C kernel's too)."""
    return np.linspace(1, height - 3, NOISE_ROW_PAIRS).astype(np.intp)


def frame_noise(frames: np.ndarray) -> np.ndarray:
    """Per frame (N, H, W): the camera noise sigma in grey units, robustly, from the frame itself.

    Differences of neighbouring rows (NOISE_ROW_PAIRS pairs spread down the frame) cancel ambient light,
    its gradient and each column's fixed offset; the stripe crosses a given row in a few columns only, so a
    median ignores it. sigma is the RMS of the differences within 5 robust sigmas (and 3 grey levels, so
    quantisation on a quiet camera still counts), over sqrt(2). Integer arithmetic and a partial sort
    keep it to a few tens of microseconds a frame.
    """
    frames = np.asarray(frames)
    n, h, w = frames.shape
    rows = noise_rows(h)
    wide = np.int32 if frames.dtype == np.uint16 else np.int16
    d = (frames[:, rows + 1, :].astype(wide) - frames[:, rows, :]).reshape(n, -1)
    a = np.abs(d)
    m = a.shape[1]
    median = np.partition(a, m // 2, axis=1)[:, m // 2].astype(np.float64)
    scale = 257.0 if frames.dtype == np.uint16 else 1.0
    cut = np.maximum(5.0 * 1.4826 * median, 3.0 * scale)[:, None]
    inside = a <= cut
    a = a.astype(np.float64)
    return np.sqrt(0.5 * (np.where(inside, a * a, 0.0).sum(axis=1) / np.maximum(inside.sum(axis=1), 1)))


def _run(hits: np.ndarray) -> np.ndarray:
    """The unbroken run (rows, ...) of hits from row 0 on (as _peaks.c: each equal row right after the last).

    Unbroken, not bridging a one-row speckle dip: bridging centred seed 12's clipped top stripe better (-0.04
    instead of -0.1 px) but carried more cells past envelope seed 29's box's trailing rim (footprint +2.3 ->
    +3.1 %, limit 3 %); unbroken, the bright tops of seeds 8, 12, 27 read within 0.04 mm of their height.
    """
    return np.cumprod(hits, axis=0, dtype=np.uint8).astype(bool)


def _too_narrow(three: np.ndarray, p: PeakParams) -> np.ndarray:
    """From the background-free samples (3, ...) at peak-1, peak, peak+1: narrower than a laser stripe.

    A lone pixel (both neighbours at the background) or a log-parabola sigma under min_sigma_px.
    """
    a, b, c = three[0], three[1], three[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        la, lb, lc = (np.log(np.maximum(v, 1e-3)) for v in (a, b, c))
        denom = la - 2.0 * lb + lc
        lone = (a <= 0) & (c <= 0)
        narrow = (a > 0) & (c > 0) & (denom < 0) & (-1.0 / denom < p.min_sigma_px ** 2)
    return lone | narrow


def extract_peaks(image: np.ndarray, params: PeakParams = PeakParams(), along: str = "columns"):
    """Stripe centre per column (`along="columns"`, stripe runs across the image) or per row ("rows").

    Returns (position float32 (n,), quality float32 (n,)); position is the row (or column) coordinate of
    the stripe centre, NaN where the column was rejected. For many frames build one PeakExtractor.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"extract_peaks needs a 2-D grey image, got shape {img.shape}")
    if along == "rows":
        img = cv2.transpose(img)
    elif along != "columns":
        raise ValueError(f"along must be 'columns' or 'rows', got {along!r}")
    return PeakExtractor(img.shape, img.dtype, params)(img)


def continuity_filter(position: np.ndarray, quality: np.ndarray, *, min_run: int = 3, max_step_px: float = 3.0):
    """Drop isolated detections: runs along a profile shorter than `min_run` columns.

    A run is a stretch of accepted columns whose neighbours' centres differ by at most `max_step_px`
    (a surface moves the stripe by a pixel or two per column even where it slopes steeply across the
    profile; noise peaks land on random rows). A real stripe on a surface wider than a few columns is
    one long run; the stray maxima of a noisy dark column (laser shadow) are runs of one or two.
    position, quality: (N, W) as PeakExtractor.batch returns; returns new arrays (quality 0 where dropped).
    """
    position = np.array(position, dtype=np.float32, copy=True)
    quality = np.array(quality, dtype=np.float32, copy=True)
    if min_run <= 1:
        return position, quality
    valid = np.isfinite(position)
    n, w = position.shape
    with np.errstate(invalid="ignore"):
        link = valid[:, 1:] & valid[:, :-1] & (np.abs(position[:, 1:] - position[:, :-1]) <= max_step_px)
    starts = valid.copy()
    starts[:, 1:] &= ~link
    run_id = np.cumsum(starts.ravel()) - 1  # every valid cell belongs to the run begun at the last start
    flat_valid = valid.ravel()
    lengths = np.bincount(run_id[flat_valid], minlength=int(starts.sum()))
    short = np.zeros(n * w, dtype=bool)
    short[flat_valid] = lengths[run_id[flat_valid]] < min_run
    short = short.reshape(n, w)
    position[short] = np.nan
    quality[short] = 0.0
    return position, quality

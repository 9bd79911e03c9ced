"""Peaks in per-column windows that follow the stripe from the previous frame, columns that lose it searched again in full.

From one frame to the next the stripe moves by a few rows in each column (the belt carries the surface under
it a step along), so most of a frame is never looked at: `RoiPeaks` searches each column only in a window of
rows round where the previous frame's stripe was in that column (+- `margin_px`, widened to whole 4-row
blocks) pooled with its neighbours' (the union over its group of 8 columns and the two groups beside it, so a
stripe appearing next to a neighbour's, as on a part's chord widening frame by frame, is seen, and so is a rival
there), with the full search's rules (peaks.PeakExtractor; the C kernel _peaks.c, or its numpy twin
PeakExtractor.windows). The columns of a group that had no stripe are searched in full (a stripe may appear
anywhere as a shadow ends). A column is searched again in full, in the same frame and alone (not the frame), when:

- it had a stripe in the previous frame and has none in its window (a part's front entering the sheet makes
  the stripe jump by tens of rows; a dropout);
- its peak lies within `edge` rows (half window + rival guard + 1) of its window's end (the true maximum may
  be just outside, the stripe moving faster than margin_px - edge rows a frame).

Then the columns within 8 of a stripe that moved (new in its column, or more than margin_px from the previous
frame's) are searched again in their window widened to take that stripe in, wave after wave while stripes keep
moving (a part's front entering: the belt's stripe still clean beside it; a stripe spreading along the profile
as a shadow ends).

The whole frame is searched when more than `max_research` columns need it (a part's front across the sheet),
when no column had a stripe, and every `refresh_frames` window frames in any case.

Where a column's stripe and every rival within reach lie in its window, its result is the full search's, bit for
bit (same block grid, same fit on the frame's own rows). What a window cannot see, until the next full search:
- a rival stripe (a reflection) outside the window: such a column keeps its stripe where a full search would
  call it a double stripe (rejected, or the other side kept with double="lower_row"/"higher_row");
- a brighter stripe appearing outside the window in a column that keeps a clean peak in it and is not beside a
  stripe that moved (a second surface lit far from the first), or a stripe appearing far from the windows in a
  column that had none while its group of 8 had one.
Its cost follows the scene: a column searched again in full reads the whole column (harsh envelope scenes with
flickering shadowed columns read 300 of 480 rows a column; a rendered paper scan 70).
Each frame's acceptance level (snr x the camera's noise) is the full search's (peaks.frame_noise, measured in
C beside the windows on the native path). Side stripes (PeakParams.side_support_cols) are decided once a frame's
searches are done, from its columns' own stripes, as in the full search.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from . import native
from .peaks import BLOCK, NOISE_ROW_PAIRS, PeakExtractor, PeakParams, noise_rows

TILE = 32              # columns whose windows are searched together (as _peaks.c's TILE)
GROUP = 8              # columns whose previous windows are pooled (as _peaks.c's GROUP)
GROW_WAVES = 64        # widened searches beside moved stripes, at most (as _peaks.c's GROW_WAVES)
INACTIVE = 0xFFFF      # a column not searched (its first block beyond any last block)


@dataclass(frozen=True)
class RoiStats:
    """What the ROI search did: frames, full searches (and why), columns searched again, rows read."""

    frames: int = 0
    full: int = 0            # whole-frame searches
    refresh: int = 0         # ... of them periodic (or the first frame, or no stripe anywhere before)
    lost: int = 0            # ... of them because more than max_research columns had to be searched again
    columns: int = 0         # columns searched again in full, alone
    grown: int = 0           # columns searched again in a window widened to a neighbour's stripe that moved
    rows_per_frame: float = 0.0   # rows read per column per frame, on average, full searches included


class RoiPeaks:
    """`roi(frame)` / `roi.batch(frames)` -> (position, quality) like PeakExtractor's, following the stripe.

    One instance per camera (it remembers where the stripe was), frames in the order they were taken; `reset()`
    forgets it (a new scan).
    """

    def __init__(self, shape: tuple[int, int], dtype=np.uint8, params: PeakParams = PeakParams(), *,
                 margin_px: int = 16, refresh_frames: int = 48, max_research: int | None = None,
                 backend: str = "auto") -> None:
        self.full = PeakExtractor(shape, dtype, params, backend=backend)
        self.shape, self.dtype, self.params, self.backend = self.full.shape, self.full.dtype, params, self.full.backend
        height, width = self.shape
        if height > 65535 - 2 * BLOCK:
            raise ValueError(f"RoiPeaks takes frames of up to 65,000 rows, got {height}")
        self.narrow = width < TILE      # narrower than one tile: every frame searched whole (a test's tiny frames)
        # a peak this near its window's end may be a maximum cut short (window +- k, rival guard beyond it)
        self.edge = self.full.k + self.full.guard + 1
        if max_research is None:
            max_research = width // 4
        for name, value, low in (("margin_px", margin_px, self.edge + 1), ("refresh_frames", refresh_frames, 1),
                                 ("max_research", max_research, 0)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"RoiPeaks {name} must be a whole number >= {low}, got {value!r}")
        self.margin, self.refresh_frames = int(margin_px), int(refresh_frames)
        self.max_research = int(max_research)
        rows = noise_rows(height)     # peaks.frame_noise's rows
        self._roi = native._Roi(self.margin, self.edge, self.refresh_frames, self.max_research,
                                (ctypes.c_int * NOISE_ROW_PAIRS)(*(int(r) for r in rows)), float(params.snr),
                                float(params.min_level * self.full.scale), float(self.full.scale))
        self._stats = np.zeros(len(native.ROI_STATS), np.int64)
        self.reset()

    def reset(self) -> None:
        """Forget where the stripe was (the next frame is searched in full)."""
        self._prev = np.full(self.shape[1], np.nan, np.float32)
        self._stats[native.ROI_STATS.index("since_full")] = 0
        self._stats[native.ROI_STATS.index("primed")] = 0

    @property
    def stats(self) -> RoiStats:
        s = dict(zip(native.ROI_STATS, (int(v) for v in self._stats)))
        rows = s["column_rows"] / (s["frames"] * self.shape[1]) if s["frames"] else 0.0
        return RoiStats(s["frames"], s["full"], s["refresh"], s["lost"], s["columns"], s["grown"], rows)

    def __call__(self, frame: np.ndarray):
        position, quality = self.batch(np.asarray(frame)[None])
        return position[0], quality[0]

    def batch(self, frames: np.ndarray):
        """Frames (N, H, W) in order -> (position (N, W), quality (N, W)) float32, as PeakExtractor.batch."""
        frames = np.asarray(frames)
        if frames.ndim != 3 or frames.shape[1:] != self.shape or frames.dtype != self.dtype:
            raise ValueError(f"frames of shape {frames.shape} {frames.dtype} given to an ROI search for "
                             f"{self.shape} {self.dtype}")
        if not frames.flags.c_contiguous:
            frames = np.ascontiguousarray(frames)
        n = len(frames)
        if n == 0:
            return np.empty((0, self.shape[1]), np.float32), np.empty((0, self.shape[1]), np.float32)
        if self.narrow:
            self._stats[:3] += n
            self._stats[5] += n * self.shape[0] * self.shape[1]
            return self.full.batch(frames)
        if self.full.native is not None:    # each frame's acceptance level measured in C (as peaks.frame_noise)
            return self.full.native.roi_batch(frames, self._roi, self._prev, self._stats)
        levels = self.full.levels(frames)
        out = [self._frame(frame, float(level)) for frame, level in zip(frames, levels)]
        return np.stack([p for p, _ in out]), np.stack([q for _, q in out])

    # ---- the numpy twin of _peaks.c's DEFINE_ROI (same steps, same order) -------------------------

    def _windows_round(self, prev: np.ndarray):
        """Each column's window (first, last block): the union of its group's previous windows and the two
        groups' beside it (those with one); a group without any: the whole column. None when no column had one."""
        height, width = self.shape
        valid = np.isfinite(prev)
        if not valid.any():
            return None
        centre = np.where(valid, prev + np.float32(0.5), 0).astype(np.int64)
        first = np.where(valid, np.maximum(centre - self.margin, 0) // BLOCK, INACTIVE)
        last = np.where(valid, np.minimum(centre + self.margin, height - 1) // BLOCK, 0)
        ng = -(-width // GROUP)
        pad = ng * GROUP - width
        lo = np.pad(first, (0, pad), constant_values=INACTIVE).reshape(ng, GROUP).min(axis=1)
        hi = np.pad(last, (0, pad), constant_values=0).reshape(ng, GROUP).max(axis=1)
        empty = lo == INACTIVE
        lo3, hi3 = lo.copy(), hi.copy()
        for shift in (1, -1):   # the groups beside (those with a stripe)
            other_lo, other_hi = np.roll(lo, shift), np.roll(hi, shift)
            beside = ~np.roll(empty, shift)
            beside[0 if shift == 1 else -1] = False
            lo3 = np.where(beside, np.minimum(lo3, other_lo), lo3)
            hi3 = np.where(beside, np.maximum(hi3, other_hi), hi3)
        lo3, hi3 = np.where(empty, 0, lo3), np.where(empty, (height + BLOCK - 1) // BLOCK - 1, hi3)
        group = np.arange(width) // GROUP
        return lo3[group], hi3[group]

    def _touched(self, first: np.ndarray, last: np.ndarray) -> int:
        """Column-rows the C kernel reads for these windows: per tile (the last one ends at the frame's edge,
        overlapping the one before) the union of its columns' windows, as _peaks.c counts them."""
        height, width = self.shape
        total = 0
        for t0 in range(0, width, TILE):
            c0 = t0 if t0 + TILE <= width else width - TILE
            on = first[c0:c0 + TILE] <= last[c0:c0 + TILE]
            if on.any():
                r0, r1 = first[c0:c0 + TILE][on].min() * BLOCK, min(height, (last[c0:c0 + TILE][on].max() + 1) * BLOCK)
                total += int(r1 - r0) * (c0 + TILE - t0)
        return total

    def _moved(self, position: np.ndarray) -> np.ndarray:
        """Columns whose stripe is new or more than margin_px rows from the previous frame's."""
        with np.errstate(invalid="ignore"):
            return np.isfinite(position) & (~np.isfinite(self._prev) | (np.abs(position - self._prev) > np.float32(self.margin)))

    def _grow(self, frame, level, position, quality, side, side_quality, own_first, own_last, done) -> None:
        """The columns within GROUP of a stripe that moved, searched again in their windows widened to take it
        in, wave after wave while stripes keep moving (as _peaks.c; in place)."""
        height, width = self.shape
        s = self._stats
        flags = done.astype(np.uint8)          # 1 done, 2 moved in this wave
        flags[self._moved(position)] |= 2
        for _ in range(GROW_WAVES):
            if not (flags & 2).any():
                break
            first, last = np.full(width, INACTIVE, np.int64), np.zeros(width, np.int64)
            listed = []
            for c in np.flatnonzero(flags & 2):
                centre = int(position[c] + np.float32(0.5))
                a, b = max(centre - self.margin, 0) // BLOCK, min(centre + self.margin, height - 1) // BLOCK
                for d in range(max(c - GROUP, 0), min(c + GROUP, width - 1) + 1):
                    if flags[d] or (a >= own_first[d] and b <= own_last[d]):
                        continue
                    if first[d] == INACTIVE:
                        listed.append(d)
                        first[d], last[d] = own_first[d], own_last[d]
                    first[d], last[d] = min(first[d], a), max(last[d], b)
            flags &= 1
            if not listed:
                break
            listed = np.array(listed)
            position[listed], quality[listed], side[listed], side_quality[listed] = self.full.windows(
                frame, first, last, listed, level)
            s[5] += self._touched(first, last)
            s[8] += len(listed)
            flags[listed] = 1 | (self._moved(position)[listed] * 2).astype(np.uint8)

    def _frame(self, frame: np.ndarray, level: float):
        height, width = self.shape
        s = self._stats
        prev = self._prev
        s[0] += 1
        windows = None if (not s[7] or s[6] >= self.refresh_frames) else self._windows_round(prev)
        full = windows is None
        if full:
            s[2] += 1
        else:
            first, last = windows
            cols = np.arange(width)
            position, quality, side, side_quality = self.full.windows(frame, first, last, cols, level)
            s[5] += self._touched(first, last)
            top, bottom = first * BLOCK, (last + 1) * BLOCK - 1
            with np.errstate(invalid="ignore"):
                lost = np.isfinite(prev) & ~np.isfinite(position)
                edge = np.isfinite(position) & (((top > 0) & (position < (top + self.edge).astype(np.float32))) |
                                                ((bottom < height - 1) & (position > (bottom - self.edge).astype(np.float32))))
            again = np.flatnonzero(lost | edge)
            own_first, own_last = first, last
            done = np.zeros(width, bool)
            if len(again) > self.max_research:
                full = True
                s[3] += 1
            elif len(again):
                first, last = np.full(width, INACTIVE, np.int64), np.zeros(width, np.int64)
                first[again], last[again] = 0, (height + BLOCK - 1) // BLOCK - 1
                position[again], quality[again], side[again], side_quality[again] = self.full.windows(
                    frame, first, last, again, level)
                s[5] += self._touched(first, last)
                s[4] += len(again)
                done[again] = True
            if not full:
                self._grow(frame, level, position, quality, side, side_quality, own_first, own_last, done)
                # side stripes last, on the frame's own stripes (PeakParams.side_support_cols; as _peaks.c)
                position, quality = self.full.side_supported(position[None], quality[None], side[None], side_quality[None])
                position, quality = position[0], quality[0]
                s[6] += 1
        if full:
            position, quality = self.full._extract(frame[None], np.full(1, level, np.float32))
            position, quality = position[0], quality[0]
            s[1] += 1
            s[5] += height * width
            s[6] = 0
        self._prev = position.astype(np.float32, copy=True)
        s[7] = 1
        return position, quality

"""Peaks in a region of interest that follows the stripe: the rows round the previous frame's stripe, the whole frame when it is lost.

From one frame to the next the stripe moves by a few rows (the belt carries the surface under it a step
along), so most of a frame is never looked at: `RoiPeaks` runs the same extractor (peaks.PeakExtractor, the
C kernel or its numpy twin) on a band of rows round where the previous frame's stripe was, widened by
`margin_px`, with the acceptance level measured on the whole frame (so a column is accepted by exactly the
rule of a full search). The whole frame is searched again when the stripe may have left the band:

- more than `lost_columns` columns that had a stripe in the previous frame have none in the band (a part's
  front entering the sheet makes the stripe jump by tens of rows in many columns at once);
- a peak lies at the band's edge (the true maximum may be just outside, a window cut short by the band);
- after at most `refresh_frames` frames searched in the band, in any case, so a stripe the band never covered
  (a few columns lighting up far from the stripe) is found in the frame after those.

Inside the band a column's result is the full search's, bit for bit, whenever its stripe and every rival
within reach lie in the band (the band starts on a 4-row block boundary, as the full search's blocks do).
What the band cannot see is a rival stripe (a reflection) outside it: such a column is kept where a full
search would have called it a double stripe, until the next full search; and up to `lost_columns` columns
whose stripe jumped out of the band at once (the first frames of a part's front, where its chord is narrow)
stay empty until the chord is wider or the next full search. 16 columns and 48 frames are where a rendered
scan's full searches fell to ~10 % of frames (3 columns: a third of them, and no gain over the full search). That is why this is a choice of the
caller (ScanParams does not turn it on by itself) and why refresh_frames is short.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .peaks import BLOCK, PeakExtractor, PeakParams

BAND_STEP = 4 * BLOCK      # band heights are rounded up to this (one extractor per height, few heights)
MAX_EXTRACTORS = 16        # band extractors kept (least recently used leaves)


@dataclass
class RoiStats:
    """What the ROI search did: frames, full searches (and why), band rows searched."""

    frames: int = 0
    full: int = 0
    lost: int = 0           # full searches because the stripe left the band
    at_edge: int = 0        # ... because a peak lay at the band's edge
    refresh: int = 0        # ... because refresh_frames had passed (or the first frame)
    rows_searched: int = 0  # rows handed to the extractor in all, full searches included


class _FixedLevel(PeakExtractor):
    """An extractor whose acceptance level is set from outside (the whole frame's, not the band's)."""

    level: np.ndarray | None = None

    def levels(self, frames: np.ndarray) -> np.ndarray:
        return self.level if self.level is not None else super().levels(frames)


class RoiPeaks:
    """`roi(frame)` / `roi.batch(frames)` -> (position, quality) like PeakExtractor's, following the stripe.

    One instance per camera (it remembers where the stripe was); `reset()` forgets it (a new scan). A batch
    (N, H, W) is searched in one band: the rows the previous batch's stripe spanned, widened by margin_px
    (the stripe moves a few rows a frame, so margin_px covers a batch of 8 at the belt's speed).
    """

    def __init__(self, shape: tuple[int, int], dtype=np.uint8, params: PeakParams = PeakParams(), *,
                 margin_px: int = 24, lost_columns: int = 16, refresh_frames: int = 48, backend: str = "auto") -> None:
        for name, value, low in (("margin_px", margin_px, 1), ("lost_columns", lost_columns, 0),
                                 ("refresh_frames", refresh_frames, 1)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"RoiPeaks {name} must be a whole number >= {low}, got {value!r}")
        self.full = _FixedLevel(shape, dtype, params, backend=backend)
        self.shape, self.dtype, self.params, self.backend = self.full.shape, self.full.dtype, params, backend
        self.margin = int(margin_px)
        self.lost_columns = int(lost_columns)
        self.refresh_frames = int(refresh_frames)
        # a peak this near a band edge may be a maximum cut short (window +- k, rival guard beyond it)
        self.edge = self.full.k + self.full.guard + 1
        self._bands: OrderedDict[int, _FixedLevel] = OrderedDict()
        self.stats = RoiStats()
        self.reset()

    def reset(self) -> None:
        self._last: np.ndarray | None = None         # the previous frame's positions
        self._rows: tuple[float, float] | None = None  # rows the previous batch's stripe spanned
        self._level: float | None = None              # acceptance level of the newest full search
        self._since_full = 0

    def _band_extractor(self, rows: int) -> _FixedLevel:
        ext = self._bands.get(rows)
        if ext is None:
            ext = _FixedLevel((rows, self.shape[1]), self.dtype, self.params, backend=self.backend)
            self._bands[rows] = ext
            if len(self._bands) > MAX_EXTRACTORS:
                self._bands.popitem(last=False)
        else:
            self._bands.move_to_end(rows)
        return ext

    def band(self) -> tuple[int, int] | None:
        """Rows [r0, r1) the next batch is searched in, or None (a full search comes next)."""
        if self._rows is None or self._level is None or self._since_full >= self.refresh_frames:
            return None
        height = self.shape[0]
        lo, hi = self._rows
        r0 = max(0, int(np.floor(lo)) - self.margin)
        r0 -= r0 % BLOCK                                   # on the full search's block grid
        r1 = int(np.ceil(hi)) + self.margin + 1
        rows = -(-(r1 - r0) // BAND_STEP) * BAND_STEP
        if rows >= height - BAND_STEP:
            return None                                     # hardly smaller than the frame
        if r0 + rows > height:
            r0 = height - rows
            r0 -= r0 % BLOCK
            rows = height - r0
        return r0, r0 + rows

    def __call__(self, frame: np.ndarray):
        position, quality = self.batch(np.asarray(frame)[None])
        return position[0], quality[0]

    def batch(self, frames: np.ndarray):
        frames = np.asarray(frames)
        if frames.ndim != 3 or frames.shape[1:] != self.shape or frames.dtype != self.dtype:
            raise ValueError(f"frames of shape {frames.shape} {frames.dtype} given to an ROI search for "
                             f"{self.shape} {self.dtype}")
        n = len(frames)
        if n == 0:
            return np.empty((0, self.shape[1]), np.float32), np.empty((0, self.shape[1]), np.float32)
        self.stats.frames += n
        band = self.band()
        if band is None:
            self.stats.refresh += n
            position, quality = self._full(frames)
        else:
            r0, r1 = band
            ext = self._band_extractor(r1 - r0)
            # the newest full search's level: the camera's noise changes slowly, and measuring it costs as
            # much as the band's search (peaks.frame_noise)
            ext.level = np.full(n, self._level, np.float32)
            position, quality = ext.batch(frames[:, r0:r1])
            position += np.float32(r0)
            self.stats.rows_searched += n * (r1 - r0)
            found = np.isfinite(position)
            before = np.vstack([self._last[None], position[:-1]]) if self._last is not None else found
            had = np.isfinite(before) if self._last is not None else np.zeros_like(found)
            lost = np.count_nonzero(had & ~found, axis=1) > self.lost_columns
            near = found & (((position < r0 + self.edge) & (r0 > 0)) |
                            ((position > r1 - 1 - self.edge) & (r1 < self.shape[0])))
            edge = near.any(axis=1) & ~lost
            self.stats.lost += int(lost.sum())
            self.stats.at_edge += int(edge.sum())
            again = lost | edge
            if again.any():
                position[again], quality[again] = self._full(frames[again])
            else:
                self._since_full += n
        seen = position[np.isfinite(position)]
        self._rows = (float(seen.min()), float(seen.max())) if seen.size else None
        self._last = position[-1].copy()
        return position, quality

    def _full(self, frames: np.ndarray):
        levels = PeakExtractor.levels(self.full, frames)
        self.full.level = levels
        position, quality = self.full.batch(frames)
        self._level = float(levels[-1])
        self._since_full = 0
        self.stats.full += len(frames)
        self.stats.rows_searched += len(frames) * self.shape[0]
        return position, quality

"""Frames in, height map out: the incremental scan builder (per frame, for the daemon) and its height map.

Each frame becomes a profile of map-frame points placed by its encoder count; each profile is resampled
once onto a fixed x grid; a height map over any y range is then interpolated between the profiles.
Interpolation never crosses a step: two neighbours whose heights differ by more than `jump_mm` give the
nearer one's value instead of a blend, so a vertical side stays sharp (wrong in at most one column).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ..calibration import Calibration
from .peaks import PeakExtractor, PeakParams
from .triangulate import Triangulator


@dataclass(frozen=True)
class ScanParams:
    """How profiles become a height map."""

    pitch_mm: float | None = None  # grid pitch in x and y; default: the camera's footprint of a pixel on the belt
    jump_mm: float = 0.8  # neighbours further apart in height are a step: no blending across
    max_gap_x: float = 4.0  # in pitches: wider holes along a profile stay NaN (laser shadow, dropouts)
    max_gap_y: float = 4.0  # in pitches: wider gaps between profiles stay NaN
    min_quality: float = 0.05  # peaks below this quality are dropped
    along: str = "columns"  # stripe runs across the image ("columns": one peak per column) or down it ("rows")
    peaks: PeakParams = field(default_factory=PeakParams)
    # double stripes in a column: "auto" keeps the one on the taller surface (side read off the
    # calibration), or "reject" / "lower_row" / "higher_row" (see PeakParams.double)
    double: str = "auto"


@dataclass
class Profile:
    """One frame's profile in map coordinates (mm); NaN where no stripe was found."""

    encoder: int
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    quality: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.z)


@dataclass
class HeightMap:
    """Heights (mm above the belt, NaN unseen) on a regular grid: row j is y0 + j*pitch_y, column i x0 + i*pitch_x."""

    z: np.ndarray
    x0: float
    y0: float
    pitch: tuple[float, float]  # (x, y) mm

    @property
    def xs(self) -> np.ndarray:
        return self.x0 + self.pitch[0] * np.arange(self.z.shape[1])

    @property
    def ys(self) -> np.ndarray:
        return self.y0 + self.pitch[1] * np.arange(self.z.shape[0])

    def meta(self) -> dict:
        return {
            "shape": [int(self.z.shape[0]), int(self.z.shape[1])],
            "origin_mm": [float(self.x0), float(self.y0)],
            "pitch_mm": [float(self.pitch[0]), float(self.pitch[1])],
            "axes": {
                "columns": "x across the belt, mm (origin_mm[0] is the centre of column 0)",
                "rows": "y along the motion, mm (origin_mm[1] is the centre of row 0; later material has larger y)",
                "values": "z up from the belt, mm, float32; NaN where nothing was seen",
            },
            "frame": "belt-fixed map frame: a belt point at y = Y passed under the laser when the belt had "
                     "travelled Y mm (encoder * mm_per_count)",
        }

    def save(self, out_dir, stem: str = "heightmap") -> None:
        out_dir = Path(out_dir)
        path = out_dir / f"{stem}.tiff"
        if not cv2.imwrite(str(path), self.z.astype(np.float32)):
            raise OSError(f"{path}: could not write the height map")
        (out_dir / f"{stem}.json").write_text(json.dumps(self.meta(), indent=2) + "\n")


def _resample(xq: np.ndarray, key: np.ndarray, group: np.ndarray, grid_group: np.ndarray, values, jump, max_gap,
              reach: float = np.inf):
    """Interpolate scattered samples onto query points, group by group, never across a step.

    key/group: samples' coordinate and group (one group per grid line); samples must be sorted by
    (group, key). xq/grid_group: query coordinates and their groups. values: list of arrays, the first
    is the height that decides what a step is. Across a step a query takes its nearer sample's values,
    if that sample is within `reach` (beyond, inside a gap at a step, nothing is known: NaN).
    Returns interpolated arrays (NaN where not covered).
    """
    big = (np.nanmax(np.abs(key)) + np.nanmax(np.abs(xq)) + 10.0) * 4.0
    sk = group * big + key
    qk = grid_group * big + xq
    right = np.searchsorted(sk, qk)
    left = right - 1
    n = len(sk)
    ok = (left >= 0) & (right < n)
    left_c = np.clip(left, 0, n - 1)
    right_c = np.clip(right, 0, n - 1)
    ok &= (group[left_c] == grid_group) & (group[right_c] == grid_group)
    span = key[right_c] - key[left_c]
    ok &= span <= max_gap
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(span > 0, (xq - key[left_c]) / span, 0.0)
    z_left, z_right = values[0][left_c], values[0][right_c]
    blend = np.abs(z_right - z_left) <= jump
    near_right = frac >= 0.5
    nearest = np.where(near_right, key[right_c] - xq, xq - key[left_c])
    ok &= blend | (nearest <= reach)
    out = []
    for v in values:
        vl, vr = v[left_c], v[right_c]
        res = np.where(blend, vl + (vr - vl) * frac, np.where(near_right, vr, vl))
        out.append(np.where(ok, res, np.nan))
    return out


def _under_envelope(group: np.ndarray, key: np.ndarray, z: np.ndarray, reach: float, jump: float, max_shift: int = 12):
    """Mask of samples (sorted by group, key) not lying more than `jump` below a neighbour within `reach`."""
    n = len(z)
    higher = np.zeros(n, dtype=bool)
    for shift in range(1, max_shift + 1):
        if shift >= n:
            break
        same = (group[shift:] == group[:-shift]) & (key[shift:] - key[:-shift] <= reach)
        if not same.any():
            break
        higher[:-shift] |= same & (z[shift:] > z[:-shift] + jump)
        higher[shift:] |= same & (z[:-shift] > z[shift:] + jump)
    return ~higher


class ScanBuilder:
    """Incremental reconstruction: add frames with their encoder counts, ask for height maps and parts.

    `add_frame(image, encoder) -> Profile` is all a live daemon calls per frame; `heightmap(y_from, y_to)`
    covers what has been seen between two belt positions (`y_of_encoder` converts counts), and
    stripeline.edge.parts.inspect.inspect_heightmap(...) cuts and measures the parts in it; `drop_before(y)` frees
    profiles that are done with.
    """

    def __init__(self, calibration: Calibration, params: ScanParams = ScanParams()) -> None:
        self.calibration = calibration
        self.params = params
        self.triangulator = Triangulator(calibration, along=params.along)
        self.mm_per_count = calibration.mm_per_count
        lut_map = self.triangulator.belt_map.belt_to_map(self.triangulator.lut.reshape(-1, 3), 0.0)
        lut_map = lut_map.reshape(self.triangulator.lut.shape)
        plausible = np.isfinite(lut_map[..., 2]) & (lut_map[..., 2] > -10) & (lut_map[..., 2] < 200)
        if params.pitch_mm is None:
            # footprint of a pixel on the belt: x step between neighbouring lines at the belt-height row
            belt_row = np.nanargmin(np.where(plausible, np.abs(lut_map[..., 2]), np.inf), axis=0)
            xs = lut_map[belt_row, np.arange(lut_map.shape[1]), 0]
            pitch = float(np.nanmedian(np.abs(np.diff(xs))))
        else:
            pitch = float(params.pitch_mm)
        self.pitch = pitch
        x_all = lut_map[..., 0][plausible]
        self.x0 = float(np.floor(np.nanmin(x_all) / pitch) * pitch)
        n_x = int(np.ceil((np.nanmax(x_all) - self.x0) / pitch)) + 1
        self.grid_x = self.x0 + pitch * np.arange(n_x)
        if params.double == "auto":
            mid = lut_map[:, lut_map.shape[1] // 2, 2]
            rows = np.flatnonzero(np.isfinite(mid))
            taller_at_lower_rows = mid[rows[0]] > mid[rows[-1]]
            double = "lower_row" if taller_at_lower_rows else "higher_row"
        else:
            double = params.double
        self.peak_params = replace(params.peaks, double=double)
        self._extractor: PeakExtractor | None = None
        self.encoders: list[int] = []
        self._rows_y: list[np.ndarray] = []  # per profile: y of each x-grid cell (float32, NaN none)
        self._rows_z: list[np.ndarray] = []
        self._spans: list[tuple[float, float]] = []  # per profile: (min y, max y), to pick profiles fast

    # ---- per frame ---------------------------------------------------------------------------

    def _extract(self, frames: np.ndarray):
        shape = frames.shape[1:]
        if self.params.along == "rows":
            frames = np.ascontiguousarray(frames.transpose(0, 2, 1))
            shape = frames.shape[1:]
        if self._extractor is None or self._extractor.shape != shape or self._extractor.dtype != frames.dtype:
            expected = tuple(self.calibration.image_size[::-1])
            if tuple(frames.shape[1:]) != expected:
                raise ValueError(f"frame of {frames.shape[2]}x{frames.shape[1]} pixels does not match the "
                                 f"calibration's image_size {expected[1]}x{expected[0]}")
            self._extractor = PeakExtractor(shape, frames.dtype, self.peak_params)
        return self._extractor.batch(frames)

    def add_frame(self, image: np.ndarray, encoder: int) -> Profile:
        """One frame (2-D, 8 or 16 bit) exposed at `encoder` -> its profile (also kept for the height map)."""
        return self.add_frames(np.asarray(image)[None], [encoder])[0]

    def add_frames(self, frames: np.ndarray, encoders) -> list[Profile]:
        """A stack of frames (N, H, W) with their encoder counts (batched extraction, same result)."""
        positions, qualities = self._extract(np.asarray(frames))
        out = []
        for position, quality, encoder in zip(positions, qualities, encoders):
            position = np.where(quality >= self.params.min_quality, position, np.nan)
            pts = self.triangulator.map_points(position, float(encoder))
            profile = Profile(int(encoder), pts[:, 0], pts[:, 1], pts[:, 2], quality)
            self._store(profile)
            out.append(profile)
        return out

    def _store(self, profile: Profile) -> None:
        valid = profile.valid
        x, y, z = profile.x[valid], profile.y[valid], profile.z[valid]
        order = np.argsort(x, kind="stable")
        x, y, z = x[order], y[order], z[order]
        n = len(self.grid_x)
        if len(x) >= 2:
            # across a side, a cell more than ~half a pitch from the last sample is in the unseen gap
            zi, yi = _resample(self.grid_x, x, np.zeros(len(x)), np.zeros(n), [z, y],
                               self.params.jump_mm, self.params.max_gap_x * self.pitch, reach=0.6 * self.pitch)
        else:
            zi = yi = np.full(n, np.nan)
        self.encoders.append(profile.encoder)
        self._rows_z.append(zi.astype(np.float32))
        self._rows_y.append(yi.astype(np.float32))
        seen = np.isfinite(yi)
        self._spans.append((float(yi[seen].min()), float(yi[seen].max())) if seen.any() else (np.inf, -np.inf))

    def drop_before(self, y_mm: float) -> int:
        """Forget profiles entirely before map y (mm); returns how many were dropped."""
        keep = 0
        while keep < len(self._rows_y) and not np.any(self._rows_y[keep] >= y_mm):
            keep += 1
        del self.encoders[:keep], self._rows_y[:keep], self._rows_z[:keep], self._spans[:keep]
        return keep

    # ---- height map --------------------------------------------------------------------------

    def y_of_encoder(self, encoder: float) -> float:
        """Map y of belt material under the laser (at x = 0, belt level) at this count."""
        return float(encoder) * float(self.triangulator.belt_map.motion_belt[1])

    def heightmap(self, y_from: float | None = None, y_to: float | None = None) -> HeightMap:
        """The height map over [y_from, y_to] (mm, map frame) from the profiles seen so far."""
        if not self._rows_y:
            raise ValueError("no profiles yet: add frames before asking for a height map")
        pitch = self.pitch
        # only profiles reaching into the range (with a margin for interpolation at its ends)
        margin = self.params.max_gap_y * pitch
        lo_q = -np.inf if y_from is None else y_from - margin
        hi_q = np.inf if y_to is None else y_to + margin
        use = [i for i, (a, b) in enumerate(self._spans) if b >= lo_q and a <= hi_q]
        if not use:
            use = list(range(len(self._spans)))
        Y = np.vstack([self._rows_y[i] for i in use]).astype(np.float64)
        Z = np.vstack([self._rows_z[i] for i in use]).astype(np.float64)
        if not np.isfinite(Y).any() and (y_from is None or y_to is None):
            raise ValueError("no stripe was found in any frame yet: nothing to build a height map from")
        lo = np.nanmin(Y) if y_from is None else y_from
        hi = np.nanmax(Y) if y_to is None else y_to
        y0 = float(np.floor(lo / pitch) * pitch)
        n_y = max(1, int(np.floor((hi - y0) / pitch)) + 1)
        grid_y = y0 + pitch * np.arange(n_y)
        n_x = len(self.grid_x)
        col = np.broadcast_to(np.arange(n_x), Y.shape)
        valid = np.isfinite(Y) & np.isfinite(Z)
        g, key, z = col[valid].astype(np.float64), Y[valid], Z[valid]
        if len(key) < 2:
            return HeightMap(np.full((n_y, n_x), np.nan, np.float32), float(self.grid_x[0]), y0, (pitch, pitch))
        order = np.lexsort((key, g))
        g, key, z = g[order], key[order], z[order]
        # A lit wall gives many points at one y, from the foot to the top; the surface there is the top.
        # Drop points with a point more than jump_mm higher within half a pitch along y (same column).
        keep = _under_envelope(g, key, z, 0.5 * pitch, self.params.jump_mm)
        g, key, z = g[keep], key[keep], z[keep]
        q_col = np.broadcast_to(np.arange(n_x, dtype=np.float64), (n_y, n_x)).ravel()
        q_y = np.broadcast_to(grid_y[:, None], (n_y, n_x)).ravel()
        (zi,) = _resample(q_y, key, g, q_col, [z], self.params.jump_mm, self.params.max_gap_y * pitch)
        return HeightMap(zi.reshape(n_y, n_x).astype(np.float32), float(self.grid_x[0]), y0, (pitch, pitch))

    def profile_spans(self) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
        """(encoders, per-profile y on the x grid, per-profile z on the x grid) for encoder spans of parts."""
        return np.asarray(self.encoders), self._rows_y, self._rows_z

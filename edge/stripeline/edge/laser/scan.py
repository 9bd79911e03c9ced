"""Frames in, height map out: the incremental scan builder (per frame, for the daemon) and its height map.

Each frame becomes a profile of map-frame points placed by its encoder count; each profile is resampled
once onto a fixed x grid; a height map over any y range is then interpolated between the profiles.
Whether two neighbouring samples are one surface (blend) or a step (no blend) is the geometric rule of
join.py: the chord between them must face the light sheet and the camera and meet both at an angle of at
least `min_incidence_deg`. A surface is joined however far apart two frames' samples fall on it (a top
tilted towards the light is swept faster than the belt moves), a vertical side, an occlusion or a laser
shadow stays a step, sharp to one column across the profile.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ..calibration import Calibration
from . import occlusion, partial
from .join import chord_joins, interpolate_line, step_split
from .peaks import PeakParams, continuity_filter
from .roi import RoiPeaks
from .triangulate import Triangulator

# The line generator stands at least this share of the camera's height above the belt (the pipeline knows the
# sheet's plane, not its fan's origin; _not_under_light allows for rays that far from parallel).
SOURCE_HEIGHT_SHARE = 0.5
# The light check looks at most this many columns aside for the fan's spread (_not_under_light's `spread`).
SPREAD_COLUMNS = 60
# A step's rim is looked for at most this many frames past its higher sample (_air_sweep): beyond, the frame next to it.
MAX_PROOF_FRAMES = 64


@dataclass(frozen=True)
class ScanParams:
    """How profiles become a height map."""

    pitch_mm: float | None = None  # grid pitch in x and y; default: the camera's footprint of a pixel on the belt
    # The most grazing surface a stripe is taken from (degrees between surface and light ray, or camera
    # ray): a chord between two samples meeting either more grazingly is a step (join.py).
    min_incidence_deg: float = 10.0
    # Frames in a row without a sample in a map column that still leave its two neighbours joinable
    # (dropped peaks); more, and what lies between is unknown.
    max_missing_frames: int = 2
    # Along a profile, columns in a row without a stripe that still leave their neighbours joinable;
    # a wider hole is light the camera did not see (hidden, or rejected): unknown, NaN.
    max_missing_columns: int = 3
    min_quality: float = 0.05  # peaks below this quality are dropped
    along: str = "columns"  # stripe runs across the image ("columns": one peak per column) or down it ("rows")
    peaks: PeakParams = field(default_factory=PeakParams)
    # double stripes in a column: "auto" keeps the one on the taller surface (side read off the
    # calibration), or "reject" / "lower_row" / "higher_row" (see PeakParams.double)
    double: str = "auto"
    # isolated detections: a run along the profile shorter than this many columns is noise (peaks.py)
    min_run: int = 3
    # The line generator's height above the belt (mm), if the rig's drawing gives it (the calibration knows the
    # sheet's plane, not where along it the fan's rays start). With it, a step's rim is bounded by the first
    # frame whose fan ray through the rim's height in that column went on down (ScanBuilder._air_sweep);
    # None: by the frame next to the higher sample.
    source_height_mm: float | None = None
    # The light sheet's half thickness (mm, normal to it), if the rig's drawing gives it: the laser-shadowed rim's samples
    # lit by part of the sheet are moved along their camera rays onto their top (laser/partial.py); None: off.
    partial_sheet_mm: float | None = None
    # Cells at a camera shadow's edge, whose stripe a part partly hid from the camera (its centre moved to the sheet's
    # edge: up to ~1 mm high), are left unseen, NaN (laser/occlusion.py); False: kept, as before.
    camera_shadow_edges: bool = True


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


def _by_column(values, group) -> np.ndarray:
    """np.lexsort((values, group)), the same permutation, fast on samples laid out column by column.

    One stable sort of a single key, column x (twice the values' range + 1) + value: it never orders two samples
    against (group, value), but rounding may tie two of one column; the permutation is lexsort's when the sorted
    groups never fall and the key strictly rises, or where it ties the values do not fall (stable: ties in
    (group, value) keep their order, as lexsort's). Otherwise (or with non-finite values) lexsort itself.
    Samples column by column come nearly sorted (a column's samples frame by frame): a near-linear sort.
    """
    values, group = np.asarray(values, dtype=np.float64), np.asarray(group, dtype=np.float64)
    if len(values) < 2:
        return np.arange(len(values))
    lo, hi = float(values.min()), float(values.max())
    if not (np.isfinite(lo) and np.isfinite(hi) and np.isfinite(group).all()):
        return np.lexsort((values, group))
    key = group * (2.0 * (hi - lo) + 1.0) + (values - lo)
    order = np.argsort(key, kind="stable")
    rise = np.diff(key[order])
    ok = bool((np.diff(group[order]) >= 0).all())
    if ok and not (rise > 0).all():
        tie = np.flatnonzero(rise <= 0)
        a, b = order[tie], order[tie + 1]
        ok = bool(((group[a] == group[b]) & (values[a] <= values[b])).all())
    return order if ok else np.lexsort((values, group))


def _marked_between(marked, r_lo, r_hi, cols) -> np.ndarray:
    """Per pair: how many rows strictly between rows r_lo and r_hi (r_lo <= r_hi) are marked in column `cols` of
    `marked` (rows x columns, bool); r_lo = r_hi gives minus its own mark (as two searches of a sorted list of the
    marks do: the rows before r_hi less those up to r_lo)."""
    up = np.zeros((marked.shape[0] + 1, marked.shape[1]), dtype=np.intp)  # up[k, c]: marks in rows before k
    np.cumsum(marked, axis=0, out=up[1:])
    return up[r_hi, cols] - up[r_lo + 1, cols]


def _near_pairs(group, key, reach: float, max_shift: int):
    """Pairs of samples (sorted by group, then key) in one group within `reach` along the key: (i, shift) for
    shift = 1, 2, ..., the first of each pair and how far on the second is. Sorted so, a pair within reach at a
    shift is one at every smaller shift too, so each shift looks only at the last one's pairs (and the search
    ends at the first shift with none)."""
    n = len(key)
    i = None
    for shift in range(1, max_shift + 1):
        if shift >= n:
            return
        if i is None:  # the first shift over every sample: slices, not gathers
            i = np.flatnonzero((group[shift:] == group[:-shift]) & (key[shift:] - key[:-shift] <= reach))
        else:
            i = i[i < n - shift]
            i = i[(group[i + shift] == group[i]) & (key[i + shift] - key[i] <= reach)]
        if not i.size:
            return
        yield i, shift


def _under_envelope(group, key, z, joins, reach: float, max_shift: int = 12):
    """Mask of samples (sorted by group, key) kept: a sample with a higher one within `reach` along the key
    that no surface could join to it (a lit wall's points below the top) is dropped."""
    lower = np.zeros(len(z), dtype=bool)
    # all shifts' pairs are asked of `joins` at once (one call, not one a shift)
    firsts, seconds = [], []
    for idx, shift in _near_pairs(group, key, reach, max_shift):
        firsts.append(idx)
        seconds.append(idx + shift)
    if not firsts:
        return ~lower
    i, j = np.concatenate(firsts), np.concatenate(seconds)
    step = ~joins(i, j)
    hi_right = z[j] > z[i]
    lower[i[step & hi_right]] = True
    lower[j[step & ~hi_right]] = True
    return ~lower


def _not_seen_through(group, key, z, sight, reach: float, above: float, max_shift: int = 8):
    """Mask of samples kept: a sample on the camera's line of sight to a lower sample of its column is air.

    sight: each sample's place along its column once moved down the camera's line of sight to the belt
    (y - dy/dz_view * z): samples on one line of sight share it. If the camera saw a lower surface through
    a point (in any frame), nothing stood there: that point is a reflection's or noise's, not a surface's.
    """
    n = len(z)
    order = _by_column(sight, group)
    gs, ss, zs, ks = group[order], sight[order], z[order], key[order]
    through = np.zeros(n, dtype=bool)
    for i, shift in _near_pairs(gs, ss, reach, max_shift):
        j = i + shift
        # points straight above one another are a wall the camera sees grazingly, not a line of sight
        sight_line = np.abs(ks[j] - ks[i]) >= 0.5 * reach
        dz = zs[j] - zs[i]
        through[i[sight_line & (dz < -above)]] = True  # the earlier one stands above a seen lower one
        through[j[sight_line & (dz > above)]] = True
    keep = np.ones(n, dtype=bool)
    keep[order[through]] = False
    return keep


def _not_under_light(group, y, z, *, sheet_s: float, above: float, beyond: float, spread=None):
    """Mask of samples kept: a sample the light passed beneath is air (a mirror's or noise's point).

    Parts stand on the belt (a height map has material from the belt up to its surface), so a sheet that
    reached a sample A further along the light's travel than P passed P's y below P; had P been a surface,
    the material under it would have stopped that light. Every sample lies on its frame's sheet y = Y + s z,
    which crosses P's y at height (Y_A - y_P) / -s (light travelling towards +y for s < 0; mirrored for
    s > 0). P is air when a sample A has y_A beyond y_P by more than `beyond` and its sheet passes under P
    by more than `above`. On lit terrain the sheets' first hits are ordered as their feet, so this drops no
    surface point; a reflected stripe lands where the sheet could not have reached (in front of the wall
    that mirrors it).

    The pipeline knows the sheet's plane, not where along it the fan's rays run: the ray that reached A
    crossed P's y in a neighbouring column, towards the line generator, by up to `spread` (per sample, in
    columns: |x| z / the generator's height). So P is air only if such an A exists in its own column and in
    the columns `spread` / 2 and `spread` outwards, each with its two neighbours: one of those rays ran under
    P itself (a ray that slipped past the side of a part to the belt behind it proves nothing about the top
    beside it).
    group: the map column (integer-valued floats), y, z: the samples; spread: signed column offsets (outwards).
    """
    n = len(z)
    if n < 2:
        return np.ones(n, dtype=bool)
    sign = 1.0 if sheet_s < 0 else -1.0  # u: position along the light's horizontal travel
    a = abs(sheet_s)
    group = np.asarray(group, dtype=np.float64)
    u = sign * np.asarray(y, dtype=np.float64)
    foot = u + a * np.asarray(z, dtype=np.float64)  # where each sample's sheet meets the belt, along u
    span = float(np.nanmax(np.abs(foot)) + np.nanmax(np.abs(u)) + 10.0) * 4.0
    order = _by_column(foot, group)
    key = group[order] * span + foot[order]
    # per column, the furthest u reached by any sheet whose foot is at or before each sample's
    reach = np.maximum.accumulate(group[order] * span + u[order]) - group[order] * span
    limit = foot - a * above  # sheets with their foot before this pass under P by more than `above`
    spread = np.zeros(n) if spread is None else np.asarray(spread, dtype=np.float64)
    # Where each column's samples start in `key` (keys of column G lie within G * span +- span / 4, so the
    # search for (G - 1/2) * span lands in the gap before them): one search per column, not per sample.
    wide = int(np.ceil(np.max(np.abs(spread), initial=0.0))) + 2     # the farthest column checked
    g_lo = int(group.min()) - wide
    starts = np.searchsorted(key, (np.arange(g_lo, int(group.max()) + wide + 1, dtype=np.float64) - 0.5) * span,
                             side="left")
    # the columns beside each checked one too: a cell next to a side carries the side's sample (the one
    # wrong column of a step), while the light there reached the belt beyond it. A sample is air only if every
    # check says so: each check looks only at the samples all before it called air (most fail the first).
    # They are taken in the keys' own order (near-sorted needles walk the keys in cache order): same indices.
    live = order
    for fraction, side in itertools.product((0.0, 0.5, 1.0), (-1.0, 0.0, 1.0)):
        if not live.size:
            break
        g = group[live] + np.rint(fraction * spread[live]) + side
        last = np.searchsorted(key, g * span + limit[live], side="left") - 1
        first = starts[g.astype(np.intp) - g_lo]
        here = last >= first
        here[here] = reach[last[here]] > u[live[here]] + beyond
        live = live[here]
    kept = np.ones(n, dtype=bool)
    kept[live] = False
    return kept


class _Rows:
    """Per-profile rows in preallocated 2-D buffers, in frame order: a map's profiles are a slice, not a stack.

    append writes one row past the end; drop_first advances the start. A full buffer is copied into a new one
    (the same size when at most half of it is live, else twice the live rows), and one under a quarter full
    into one twice its live rows: memory stays within twice the most rows ever kept (MIN_CAPACITY at least)
    and copying amortised O(1) a row. A view handed out (read-only) never changes: rows are written only past
    the live end, and a copy goes into a new array.
    """

    MIN_CAPACITY = 64

    def __init__(self, fields: dict) -> None:
        self._fields = fields  # name -> (row shape, dtype)
        self._cap = self.MIN_CAPACITY
        self._a = self._alloc(self._cap)
        self.start = self.end = 0

    def _alloc(self, capacity: int) -> dict:
        return {k: np.empty((capacity, *shape), dtype) for k, (shape, dtype) in self._fields.items()}

    def _move(self, capacity: int) -> None:
        n = self.end - self.start
        new = self._alloc(capacity)
        for k, a in self._a.items():
            new[k][:n] = a[self.start:self.end]
        self._a, self._cap, self.start, self.end = new, capacity, 0, n

    def __len__(self) -> int:
        return self.end - self.start

    def append(self, **row) -> None:
        if self.end == self._cap:
            n = self.end - self.start
            self._move(self._cap if 2 * n <= self._cap else 2 * n)
        i = self.end
        for k, v in row.items():
            self._a[k][i] = v
        self.end += 1

    def drop_first(self, count: int) -> None:
        self.start += min(int(count), self.end - self.start)
        if self._cap > self.MIN_CAPACITY and 4 * (self.end - self.start) < self._cap:
            self._move(max(self.MIN_CAPACITY, 2 * (self.end - self.start)))

    def view(self, name: str, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """Rows [lo, hi) of the live ones (read-only)."""
        n = self.end - self.start
        hi = n if hi is None else hi
        v = self._a[name][self.start + lo:self.start + hi]
        v.flags.writeable = False
        return v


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
        if not 0.0 < params.min_incidence_deg < 90.0:
            raise ValueError(f"ScanParams.min_incidence_deg must be between 0 and 90 degrees, got {params.min_incidence_deg}")
        if int(params.max_missing_frames) < 0 or int(params.min_run) < 1:
            raise ValueError("ScanParams.max_missing_frames must be >= 0 and min_run >= 1")
        if params.source_height_mm is not None and not (isinstance(params.source_height_mm, (int, float))
                                                        and np.isfinite(params.source_height_mm)
                                                        and params.source_height_mm > 0):
            raise ValueError(f"ScanParams.source_height_mm must be the line generator's height above the belt in mm "
                             f"(a positive number) or None, got {params.source_height_mm!r}")
        if params.partial_sheet_mm is not None and not (isinstance(params.partial_sheet_mm, (int, float))
                                                        and np.isfinite(params.partial_sheet_mm)
                                                        and params.partial_sheet_mm > 0):
            raise ValueError(f"ScanParams.partial_sheet_mm must be the light sheet's half thickness in mm (a positive "
                             f"number) or None, got {params.partial_sheet_mm!r}")
        # What the join rule needs to know of the rig, in map coordinates (join.py):
        belt_map = self.triangulator.belt_map
        normal = belt_map.vector_to_map(calibration.laser_plane.normal[None])[0]
        if abs(normal[1]) < 1e-9:
            raise ValueError("the light sheet runs along the motion: no height map can be built")
        # the sheet at a fixed x: y = Y + s z, Y where it meets the belt (moves with the encoder)
        self.sheet_s = float(-normal[2] / normal[1])
        some = lut_map[plausible][0]
        self._sheet_k = float(normal @ some)  # map plane n.p = k at encoder 0
        self._sheet_n = normal
        self._camera0 = belt_map.to_map(np.zeros((1, 3)), 0.0)[0]  # camera centre in the map at encoder 0
        # Measurement noise in height: half a pixel row of stripe position (the peaks' worst sub-pixel error
        # on a noisy camera is well below it), a height change no step is made of.
        dz_row = np.abs(np.diff(lut_map[..., 2], axis=0))
        self.noise_z = 0.5 * float(np.nanmedian(np.where(np.isfinite(dz_row), dz_row, np.nan)))
        self._shadow_band_mm = occlusion.window_band_mm(self.triangulator, self.peak_params.half_window)
        self._extractor: RoiPeaks | None = None
        self._next_frame = 0
        n = len(self.grid_x)
        # per profile (issue 16: rows in buffers, a cut's profiles a slice of them):
        self._rows = _Rows({
            "encoder": ((), np.int64),
            "frame": ((), np.int64),      # its frame number (counts on across drop_before)
            # y of each x-grid cell (NaN none). float64: y is belt travel in mm, 8e8 past an encoder's u32 wrap,
            # where float32 steps by 64 mm and the cut of a part found an empty map (issue 12 soak)
            "y": ((n,), np.float64),
            "z": ((n,), np.float32),
            "gap": ((n,), np.bool_),      # the cells inside a step's gap across it
            "hole_lo": ((n,), np.float32),  # heights round its dropouts
            "hole_hi": ((n,), np.float32),
            "travel": ((), np.float64),   # its sheet's travel (foot = _sheet_y0(x) + travel)
            "span": ((2,), np.float64),   # (min y, max y) of its finite cells, to pick profiles fast
            "top": ((), np.float64),      # its highest y (NaN: none), for drop_before
        })

    @property
    def encoders(self) -> list[int]:
        """The kept profiles' encoder counts, in frame order."""
        return self._rows.view("encoder").tolist()

    @property
    def _rows_y(self) -> np.ndarray:
        """(profiles, x grid) y of each kept profile's cells (float64, NaN none; read-only)."""
        return self._rows.view("y")

    @property
    def _rows_z(self) -> np.ndarray:
        """(profiles, x grid) heights of each kept profile's cells (float32, NaN none; read-only)."""
        return self._rows.view("z")

    def _sheet_y0(self, x) -> np.ndarray:
        """Y (sheet meets the belt) at encoder 0 for map x: the sheet's offset per column."""
        n = self._sheet_n
        return (self._sheet_k - n[0] * np.asarray(x, dtype=np.float64)) / n[1]

    def _camera_view(self, x, y, z):
        """Direction from map samples to the camera when their frame was taken: (vx, vy, vz)."""
        x, y, z = (np.asarray(v, dtype=np.float64) for v in (x, y, z))
        travel = (y - self.sheet_s * z) - self._sheet_y0(x)  # the sheet's (and the camera's) travel in y
        c = self._camera0
        return c[0] - x, c[1] + travel - y, c[2] - z

    def _view_slope(self, x) -> np.ndarray:
        """dy/dz of the camera's line of sight from the belt at map x (the same at every count)."""
        c = self._camera0
        return (c[1] - self._sheet_y0(x)) / c[2]

    def _joins_y(self, x, y_a, z_a, y_b, z_b) -> np.ndarray:
        """The join rule for two samples of one map column (y_b >= y_a): one surface, not a step."""
        vx, vy, vz = self._camera_view(x, 0.5 * (y_a + y_b), 0.5 * (z_a + z_b))
        return chord_joins(y_b - y_a, z_b - z_a, vy, vz, sheet_s=self.sheet_s,
                           min_incidence_deg=self.params.min_incidence_deg, noise_z=self.noise_z)

    def _joins_x(self, x_a, y_a, z_a, x_b, y_b, z_b) -> np.ndarray:
        """The join rule along one profile (one sheet): the chord in 3-D against the sheet's ray and the camera's."""
        dx, dy, dz = x_b - x_a, y_b - y_a, z_b - z_a
        dz_eff = np.sign(dz) * np.maximum(np.abs(dz) - self.noise_z, 0.0)
        dy_eff = dy * np.divide(dz_eff, dz, out=np.zeros_like(dz), where=dz != 0)
        # Per component, as np.stack / np.linalg.norm / np.cross compute them (the same operations in the same
        # order, so the same bits) without their per-call overhead, which was most of a profile's cost.
        t0, t1, t2 = dx, dy_eff, dz_eff
        norm_t = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        v0, v1, v2 = self._camera_view(0.5 * (x_a + x_b), 0.5 * (y_a + y_b), 0.5 * (z_a + z_b))
        v_norm = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        v0, v1, v2 = v0 / v_norm, v1 / v_norm, v2 / v_norm
        sin_min = np.sin(np.radians(self.params.min_incidence_deg))

        def cross_norm(b0, b1, b2):
            c0, c1, c2 = t1 * b2 - t2 * b1, t2 * b0 - t0 * b2, t0 * b1 - t1 * b0
            return np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)

        with np.errstate(invalid="ignore", divide="ignore"):
            to_light = self._to_fan(t0 / norm_t, t1 / norm_t, t2 / norm_t, 0.5 * (x_a + x_b), 0.5 * (z_a + z_b))
            to_camera = cross_norm(v0, v1, v2) / norm_t
        return ((to_light >= sin_min) & (to_camera >= sin_min)) | (norm_t <= 1e-9)

    def _to_fan(self, t0, t1, t2, x, z):
        """sin of the least angle between unit chords t and any ray the fan may have sent to (x, z).

        The pipeline knows the sheet's plane, not where along it the line generator stands: a ray reaching x
        comes from above the camera (as _not_under_light assumes) at least SOURCE_HEIGHT_SHARE of its height
        up, so it leans across the belt by anything from nothing (the ray (0, s, 1)) to (x - camera x) /
        (that height - z). A chord that any of those rays grazes may be a laser shadow's edge across the
        profile (the light passing a part's rim to the belt beside it), and is a step.
        """
        r0 = np.array([0.0, self.sheet_s, 1.0]) / np.hypot(self.sheet_s, 1.0)
        lean = -(np.asarray(x, dtype=np.float64) - self._camera0[0]) / np.maximum(
            SOURCE_HEIGHT_SHARE * self._camera0[2] - np.asarray(z, dtype=np.float64), 1.0)
        norm1 = np.sqrt(lean * lean + 1.0 + self.sheet_s ** 2)
        a0, a1, a2 = lean / norm1, self.sheet_s / norm1, 1.0 / norm1  # the most leaning ray
        # that ray in the plane's basis (r0, w): cu along r0, cw > 0 along w
        cu = a1 * r0[1] + a2 * r0[2]
        w0, w1, w2 = a0, a1 - cu * r0[1], a2 - cu * r0[2]
        cw = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        safe = np.where(cw > 1e-12, cw, 1.0)
        w0, w1, w2 = w0 / safe, w1 / safe, w2 / safe
        pu = t1 * r0[1] + t2 * r0[2]
        pw = t0 * w0 + t1 * w1 + t2 * w2
        flip = np.where(pu < 0, -1.0, 1.0)  # a chord is a line: either sense
        pu, pw = pu * flip, pw * flip
        # normal of the plane of the rays: r0 x w
        n0, n1, n2 = r0[1] * w2 - r0[2] * w1, r0[2] * w0, -r0[1] * w0
        off_plane = np.abs(t0 * n0 + t1 * n1 + t2 * n2)
        between = (cw > 1e-12) & (pw >= 0) & (pw * cu <= cw * pu)
        c0, c1, c2 = t1 * a2 - t2 * a1, t2 * a0 - t0 * a2, t0 * a1 - t1 * a0
        to_leaning = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        d0, d1, d2 = t1 * r0[2] - t2 * r0[1], -t0 * r0[2], t0 * r0[1]  # t x r0
        to_plain = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        # inside the fan's arc the least angle is to the rays' plane, else to the nearer end ray
        return np.where(between, off_plane, np.minimum(to_plain, to_leaning))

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
            # per-column windows that follow the stripe (laser/roi.py; issue 16: the full search's parts and maps on the 30 envelope seeds)
            self._extractor = RoiPeaks(shape, frames.dtype, self.peak_params)
        return self._extractor.batch(frames)

    def add_frame(self, image: np.ndarray, encoder: int) -> Profile:
        """One frame (2-D, 8 or 16 bit) exposed at `encoder` -> its profile (also kept for the height map)."""
        return self.add_frames(np.asarray(image)[None], [encoder])[0]

    def add_frames(self, frames: np.ndarray, encoders) -> list[Profile]:
        """A stack of frames (N, H, W) with their encoder counts (batched extraction, same result)."""
        positions, qualities = self._extract(np.asarray(frames))
        # isolated detections along each profile are noise, not surface (peaks.continuity_filter)
        positions, qualities = continuity_filter(positions, qualities, min_run=self.params.min_run)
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
            joined = self._joins_x(x[:-1], y[:-1], z[:-1], x[1:], y[1:], z[1:])
            split = 0.5 * (x[:-1] + x[1:])  # one sheet: a side is where the profile jumps
            # a column's footprint shrinks a little on tall parts (nearer the camera): 10 % slack
            side = ~joined  # a side: the profile jumps (a hole too wide to bridge is unknown, not a side)
            joined &= np.diff(x) <= (int(self.params.max_missing_columns) + 1) * 1.1 * self.pitch
            # across a side, a cell more than ~half a pitch from the last sample is in the unseen gap
            zi, yi = interpolate_line(self.grid_x, x, np.zeros(len(x)), np.zeros(n), [z, y], joined, split,
                                      reach=0.6 * self.pitch)
            # the cells of a step's unseen gap across the profile: this frame saw a side there, not a dropout
            pair = np.searchsorted(x, self.grid_x) - 1
            inside = (pair >= 0) & (pair < len(x) - 1)
            gap = inside & ~np.isfinite(zi)
            hole = gap.copy()
            gap[inside] &= side[pair[inside]]
            # the other unseen cells between two samples (a dropout): the heights round them, to check a
            # column's join across this frame against (see heightmap)
            hole &= ~gap
            hole_lo, hole_hi = np.full(n, np.nan, np.float32), np.full(n, np.nan, np.float32)
            at = pair[hole]
            hole_lo[hole] = np.minimum(z[at], z[at + 1])
            hole_hi[hole] = np.maximum(z[at], z[at + 1])
            # where this frame's sheet meets the belt, less the sheet's offset per column (one number a frame)
            travel = float(y[0] - self.sheet_s * z[0] - self._sheet_y0(x[0]))
        else:
            zi = yi = np.full(n, np.nan)
            gap = np.zeros(n, dtype=bool)
            hole_lo = hole_hi = np.full(n, np.nan, np.float32)
            travel = np.nan
        seen = np.isfinite(yi)
        span = (float(yi[seen].min()), float(yi[seen].max())) if seen.any() else (np.inf, -np.inf)
        # the storing casts as astype does (z to float32)
        self._rows.append(encoder=profile.encoder, frame=self._next_frame, y=yi, z=zi, gap=gap, hole_lo=hole_lo,
                          hole_hi=hole_hi, travel=travel, span=span, top=np.fmax.reduce(yi))
        self._next_frame += 1

    def drop_before(self, y_mm: float) -> int:
        """Forget the profiles before the first one with a cell at or beyond map y (mm); returns how many were dropped."""
        with np.errstate(invalid="ignore"):
            beyond = np.flatnonzero(self._rows.view("top") >= y_mm)  # a NaN top (nothing seen) is never beyond
        keep = int(beyond[0]) if beyond.size else len(self._rows)
        self._rows.drop_first(keep)
        return keep

    # ---- height map --------------------------------------------------------------------------

    def y_of_encoder(self, encoder: float) -> float:
        """Map y of belt material under the laser (at x = 0, belt level) at this count."""
        return float(encoder) * float(self.triangulator.belt_map.motion_belt[1])

    def _use(self, lo_q: float, hi_q: float) -> tuple[int, int]:
        """The profiles [u0, u1) (consecutive, of the kept ones) a map over [lo_q, hi_q] is made from."""
        spans = self._rows.view("span")
        n = len(spans)
        inside = np.flatnonzero((spans[:, 1] >= lo_q) & (spans[:, 0] <= hi_q))
        if not inside.size:
            return 0, n
        # a join spans consecutive frames, however far apart they land: take the frames round the range
        extra = int(self.params.max_missing_frames) + 2
        return max(0, int(inside[0]) - extra), min(n, int(inside[-1]) + extra + 1)

    def part_columns(self, y_from: float, y_to: float, *, above_mm: float, margin_mm: float,
                     min_samples: int = 2) -> tuple[int, int] | None:
        """Map columns [c0, c1) a cut over [y_from, y_to] needs: those where at least `min_samples` profile
        samples on that stretch stand above `above_mm`, widened by `margin_mm` each way; None: nothing there."""
        if not len(self._rows):
            return None
        u0, u1 = self._use(y_from - self.pitch, y_to + self.pitch)
        Y, Z = self._rows.view("y", u0, u1), self._rows.view("z", u0, u1)
        with np.errstate(invalid="ignore"):
            high = (Z > above_mm) & (Y >= y_from - self.pitch) & (Y <= y_to + self.pitch)
        cols = np.flatnonzero(np.count_nonzero(high, axis=0) >= min_samples)
        if not cols.size:
            return None
        margin = int(np.ceil(margin_mm / self.pitch))
        return max(0, int(cols[0]) - margin), min(len(self.grid_x), int(cols[-1]) + 1 + margin)

    def heightmap(self, y_from: float | None = None, y_to: float | None = None, *,
                  columns: tuple[int, int] | None = None) -> HeightMap:
        """The height map over [y_from, y_to] (mm, map frame) from the profiles seen so far.

        columns: only map columns [c0, c1) are made (the others NaN, unseen), each cell of them the whole
        map's bit for bit: every rule works along one column but the light check, which looks at most its
        fan's spread aside, and the columns that far beyond are taken in and then left out (issue 16: a part
        end maps the part's columns, not the belt's width)."""
        if not len(self._rows):
            raise ValueError("no profiles yet: add frames before asking for a height map")
        pitch = self.pitch
        lo_q = -np.inf if y_from is None else y_from - pitch
        hi_q = np.inf if y_to is None else y_to + pitch
        u0, u1 = self._use(lo_q, hi_q)
        rows = self._rows
        # slices of the buffers (read-only views); heights are widened to float64 once the columns are known
        Y, Z32 = rows.view("y", u0, u1), rows.view("z", u0, u1)
        frames = rows.view("frame", u0, u1)
        F = np.broadcast_to(frames.astype(np.float64)[:, None], Y.shape)
        G, H_lo, H_hi = rows.view("gap", u0, u1), rows.view("hole_lo", u0, u1), rows.view("hole_hi", u0, u1)
        travel = rows.view("travel", u0, u1)
        f_first = int(frames[0])  # frames of `use` are consecutive: row = frame - f_first
        if (y_from is None or y_to is None) and not np.isfinite(Y).any():
            raise ValueError("no stripe was found in any frame yet: nothing to build a height map from")
        lo = np.nanmin(Y) if y_from is None else y_from
        hi = np.nanmax(Y) if y_to is None else y_to
        y0 = float(np.floor(lo / pitch) * pitch)
        n_y = max(1, int(np.floor((hi - y0) / pitch)) + 1)
        grid_y = y0 + pitch * np.arange(n_y)
        n_x = len(self.grid_x)
        a = b = None
        if columns is not None:
            k0, k1 = max(0, int(columns[0])), min(n_x, int(columns[1]))
            if k1 <= k0:
                return HeightMap(np.full((n_y, n_x), np.nan, np.float32), float(self.grid_x[0]), y0, (pitch, pitch))
            # how far aside the light check looks from these columns (its spread, below, bounded by the
            # tallest sample there and the farthest column from the camera), and one more for its neighbours
            with np.errstate(invalid="ignore"):  # float32's maximum widened: float64's maximum
                z_top = max(float(np.nanmax(Z32[:, k0:k1], initial=0.0)), 0.0)
            off = float(np.max(np.abs(self.grid_x[[k0, k1 - 1]] - self._camera0[0])))
            source = SOURCE_HEIGHT_SHARE * self._camera0[2]
            if self.params.source_height_mm is not None:  # _air_sweep's rays land up to this far aside too
                source = min(source, max(float(self.params.source_height_mm) - z_top, 1.0))
            aside = min(int(np.ceil(off * z_top / (source * pitch))), SPREAD_COLUMNS) + 2
            a, b = max(0, k0 - aside), min(n_x, k1 + aside)
            Y, Z32, F, G, H_lo, H_hi = Y[:, a:b], Z32[:, a:b], F[:, a:b], G[:, a:b], H_lo[:, a:b], H_hi[:, a:b]
        Z = Z32.astype(np.float64)
        # the samples column by column, each column's frame by frame (the sorts below find them nearly in order;
        # every rule sees a column's samples in frame order, as row by row)
        valid = (np.isfinite(Y) & np.isfinite(Z)).T
        g = np.repeat(np.arange(n_x if a is None else b - a, dtype=np.float64) + (0 if a is None else a),
                      np.count_nonzero(valid, axis=1))
        key, z, frame = Y.T[valid], Z.T[valid], F.T[valid]
        if len(key) < 2:
            return HeightMap(np.full((n_y, n_x), np.nan, np.float32), float(self.grid_x[0]), y0, (pitch, pitch))
        seen = _not_seen_through(g, key, z, key - self._view_slope(self.grid_x[g.astype(np.intp)]) * z,
                                 pitch, 3.0 * self.noise_z)
        g, key, z, frame = g[seen], key[seen], z[seen], frame[seen]
        # the fan's rays spread from the line generator, at least SOURCE_HEIGHT_SHARE of the camera's height up
        off_axis = self.grid_x[g.astype(np.intp)] - self._camera0[0]
        spread = off_axis * np.maximum(z, 0.0) / (SOURCE_HEIGHT_SHARE * self._camera0[2] * pitch)
        lit = _not_under_light(g, key, z, sheet_s=self.sheet_s, above=3.0 * self.noise_z, beyond=pitch,
                               spread=np.clip(spread, -SPREAD_COLUMNS, SPREAD_COLUMNS))
        g, key, z, frame = g[lit], key[lit], z[lit], frame[lit]
        # by column, then y, then frame: the samples come frame by frame (rows) and lexsort is stable, so
        # (key, g) orders ties in y by frame
        order = _by_column(key, g)
        g, key, z, frame = g[order], key[order], z[order], frame[order]
        xg = self.grid_x[g.astype(np.intp)]

        def joins(i, j):
            return self._joins_y(xg[i], key[i], z[i], key[j], z[j])

        # A lit wall gives many points at one y, from the foot to the top; the surface there is the top.
        keep = _under_envelope(g, key, z, joins, 0.5 * pitch)
        # every frame that saw something in a column (a lit wall's points too, though dropped): what
        # lies between two kept neighbours was seen unless frames between saw nothing there (rows: frames
        # from f_first, columns from c_first, as the slab's)
        c_first = 0 if a is None else a
        sampled = np.zeros(Y.shape, dtype=bool)
        sampled[(frame - f_first).astype(np.intp), (g - c_first).astype(np.intp)] = True
        g, key, z, frame, xg = g[keep], key[keep], z[keep], frame[keep], xg[keep]
        joined = self._joins_y(xg[:-1], key[:-1], z[:-1], key[1:], z[1:])  # joins(i, i + 1), on views
        rims = None
        if self.params.partial_sheet_mm is not None:  # a rim's partial-sheet samples onto their top (partial.py)
            half = float(self.params.partial_sheet_mm) / abs(float(self._sheet_n[1]))  # in sheet travel
            rims = partial.rim_candidates(g, key, z, joined, noise_z=self.noise_z, sheet_s=self.sheet_s, max_travel_mm=half,
                                          sides=(partial.shadowed_side(self.sheet_s),))
            _, vy, vz = self._camera_view(xg[rims.sample], key[rims.sample], z[rims.sample])
            key0, z0 = key, z
            key, z, moved = partial.onto_surface(key, z, vy, vz, rims, sheet_s=self.sheet_s, max_travel_mm=half,
                                                 noise_z=self.noise_z)
            p = partial.rejoin_pairs(rims, moved)
            joined[p] = self._joins_y(xg[p], key[p], z[p], key[p + 1], z[p + 1])
        # neighbours more frames apart than dropouts explain: what lies between was not seen
        f_lo, f_hi = np.minimum(frame[1:], frame[:-1]), np.maximum(frame[1:], frame[:-1])
        r_lo, r_hi = (f_lo - f_first).astype(np.intp), (f_hi - f_first).astype(np.intp)
        c_right = (g[1:] - c_first).astype(np.intp)  # the right sample's column (a pair across columns: no join)
        between = _marked_between(sampled, r_lo, r_hi, c_right)
        seen_between = (f_hi - f_lo - 1 - between) <= int(self.params.max_missing_frames)
        # a frame between that saw a side cross this column (a step across its profile) makes the two a step
        # here too: a column running along a part's curved rim, not a surface sloping from the top to the belt;
        # G: every frame whose profile had a step's gap in a column (it saw a side cross that column there)
        sides_between = _marked_between(G, r_lo, r_hi, c_right)
        joined &= seen_between & (sides_between == 0) & (g[1:] == g[:-1])
        # what a frame between saw in this column, or round it when it missed it: a sample, or the heights
        # either side of the dropout its profile had there
        # either side of the dropout its profile had there. A sample only ever proves the surface went on
        # higher (a top beyond where the chord drops to the belt): one below the chord may be noise a
        # join smooths over, so the bound above it is open.
        with np.errstate(invalid="ignore"):
            saw_lo = np.where(np.isfinite(H_lo), H_lo, Z)
            saw_hi = np.where(np.isfinite(H_hi), H_hi, np.where(np.isfinite(Z), np.inf, np.nan))
        joined &= self._between_agree(g, key, z, frame, joined, saw_lo, saw_hi, travel, f_first, 0 if a is None else a)
        # At a step the higher side continues with its own slope (that of its joined neighbour pair) up
        # to where the lower sample's sheet proves air; the lower side stays level (join.step_split).
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.where(joined, np.diff(z) / np.diff(key), np.nan)
        slope = np.where(np.isfinite(slope), slope, np.nan)
        slope_before = np.concatenate([[np.nan], slope[:-1]])  # the pair left of each pair
        slope_after = np.concatenate([slope[1:], [np.nan]])
        left_high = z[:-1] >= z[1:]
        # A step's split and its sides' slopes are made for the pairs not joined only: interpolate_line blends a
        # joined pair and reads them across a step alone (the others keep a split at +inf and level sides).
        st = np.flatnonzero(~joined)
        lh = left_high[st]
        slope_high = np.nan_to_num(np.where(lh, slope_before[st], slope_after[st]))
        # with the fan's origin known: the first frame from the higher sample on whose ray through it went on down
        sweep = (None if self.params.source_height_mm is None else
                 self._air_sweep(g, key, z, frame, joined, Z, travel, f_first, 0 if a is None else a)[st])
        split = np.full(len(joined), np.inf)
        split[st] = step_split(key[st], z[st], key[st + 1], z[st + 1], sheet_s=self.sheet_s, slope_high=slope_high,
                               frames_apart=np.abs(frame[st + 1] - frame[st]), sweep=sweep)
        if rims is not None:  # a moved rim's step: between its lit point and its sheet's plane on the top
            split = partial.rim_splits(split, key, z, key0, z0, rims, moved, sheet_s=self.sheet_s)
        # ... but never rising past its last sample: the last frames before a sheet leaves a top see only the
        # part of the sheet's thickness still on it, and that stripe triangulates high (it lies behind the
        # sheet's centre plane), so a rise into a step is not extrapolated
        slope_left, slope_right = np.zeros(len(joined) + 1), np.zeros(len(joined) + 1)
        slope_left[st] = np.where(lh, np.minimum(np.nan_to_num(slope_before[st]), 0.0), 0.0)
        slope_right[st] = np.where(lh, 0.0, np.maximum(np.nan_to_num(slope_after[st]), 0.0))
        # The lower side fills a step's gap (a laser shadow) from the lower of its sample and that
        # sample's joined neighbour beyond: one noisy or mixed sample does not lift a whole shadow.
        z_prev = np.concatenate([[np.nan], np.where(joined[:-1], z[:-2], np.nan)])  # left sample's left neighbour
        z_next = np.concatenate([np.where(joined[1:], z[2:], np.nan), [np.nan]])  # right sample's right neighbour
        # The higher side likewise: the last frames on a top see only part of the sheet's thickness and
        # triangulate high, so its last sample alone does not set the rim's height either.
        base_left = np.fmin(z[:-1], z_prev)
        base_right = np.fmin(z[1:], z_next)
        reach = np.where(seen_between, np.inf, pitch)
        # queries column by column (the samples' order: the searches walk them in cache order), then transposed
        q0, q1 = (0, n_x) if a is None else (k0, k1)
        shadow_margin = 3.0 * self.noise_z  # a camera shadow's occluder stands this far above the line of sight
        if a is not None and self.params.camera_shadow_edges:
            # with the occluders aside as far as one can hide a cell of these columns from the camera (the cut
            # is then the whole map's there); the query is the cut's largest cost, so no further
            with np.errstate(invalid="ignore"):
                z_lo, z_hi = float(np.nanmin(Z32, initial=np.inf)), float(np.nanmax(Z32, initial=-np.inf))
            occluder_reach = None if not z_hi >= z_lo else occlusion.reach_columns(
                self._camera_view, self.grid_x[[k0, k1 - 1]], grid_y[[0, -1]], z_lo, z_hi,
                margin_mm=shadow_margin, pitch=pitch)
            if occluder_reach is None:
                q0, q1 = a, b
            else:
                q0, q1 = max(a, k0 - occluder_reach), min(b, k1 + occluder_reach)
        q_col = np.broadcast_to(np.arange(q0, q1, dtype=np.float64)[:, None], (q1 - q0, n_y)).ravel()
        q_y = np.broadcast_to(grid_y[None, :], (q1 - q0, n_y)).ravel()
        (zi,) = interpolate_line(q_y, key, g, q_col, [z], np.append(joined, False), np.append(split, np.inf),
                                 reach=np.append(reach, pitch), slope_left=slope_left, slope_right=slope_right,
                                 base_left=np.append(base_left, 0.0), base_right=np.append(base_right, 0.0))
        z_map = np.full((n_y, n_x), np.nan, np.float32) if a is not None else None
        if z_map is None:
            z_map = np.ascontiguousarray(zi.reshape(n_x, n_y).T).astype(np.float32)
        else:
            z_map[:, q0:q1] = zi.reshape(q1 - q0, n_y).T
        if self.params.camera_shadow_edges:  # stripes a part cut from the camera's view: unseen (laser/occlusion.py)
            queried = z_map[:, q0:q1]  # (a view: the columns queried, the others are unseen)
            queried[occlusion.shadow_edge(queried, self.grid_x[q0:q1], grid_y, self._camera_view,
                                          band_mm=self._shadow_band_mm, sheet_s=self.sheet_s,
                                          margin_mm=shadow_margin)] = np.nan
            if a is not None:
                z_map[:, q0:k0], z_map[:, k1:q1] = np.nan, np.nan
        return HeightMap(z_map, float(self.grid_x[0]), y0, (pitch, pitch))

    def _air_sweep(self, g, key, z, frame, joined, rows_z, travel, f_first, c_first) -> np.ndarray:
        """Per neighbour pair of a column: where the sheet meets the belt of the first frame, from the higher
        sample on towards the lower, whose light proved air at P, the higher side's height in that column
        (join.step_split bounds the higher surface by that sheet); the frame next to the higher sample when
        none did within MAX_PROOF_FRAMES.

        The fan's ray through P comes from the line generator (params.source_height_mm above the belt, over the
        camera's x, as _not_under_light assumes) and, had P been air, went on outwards to the lower side's height
        `offset` columns away: the frame proves air at P when its profile half way there or there (or a column
        beside) is nearer the lower side than the higher (half way: the ray may have met the side of a top whose
        chord begins at its landing column). A lower sample in P's own column is no proof: its ray crossed P's height
        nearer the camera's x, past the end of the top's chord on that sheet, while the top went on at P unseen
        (a grazing, dark top's stripe lost, the belt's beyond kept). A frame that saw the higher side in P's
        column ends the search (the surface went on to its sheet): the frame next to the higher sample, as
        without the generator's height.
        """
        x = self.grid_x[g.astype(np.intp)]
        foot = key - self.sheet_s * z  # where each sample's sheet meets the belt
        a_high = z[:-1] >= z[1:]
        apart = frame[1:] - frame[:-1]
        foot_hi, foot_lo = np.where(a_high, foot[:-1], foot[1:]), np.where(a_high, foot[1:], foot[:-1])
        sweep = foot_hi + (foot_lo - foot_hi) / np.maximum(np.abs(apart), 1.0)  # as join.step_split's default
        cand = np.flatnonzero(~joined & (g[1:] == g[:-1]) & (apart != 0) & (np.abs(np.diff(z)) > 3.0 * self.noise_z))
        if not cand.size:
            return sweep
        hi = np.where(a_high[cand], cand, cand + 1)
        f_h = frame[hi].astype(np.intp)
        step = np.where(a_high[cand], 1, -1) * np.sign(apart[cand]).astype(np.intp)  # from the higher towards the lower
        z_hi, z_lo = z[hi], np.minimum(z[cand], z[cand + 1])
        col = g[cand].astype(np.intp) - c_first
        height = float(self.params.source_height_mm)
        with np.errstate(invalid="ignore", divide="ignore"):
            offset = (x[cand] - self._camera0[0]) * (z_hi - z_lo) / (np.maximum(height - z_hi, 1.0) * self.pitch)
        land = col + np.rint(np.clip(offset, -SPREAD_COLUMNS, SPREAD_COLUMNS)).astype(np.intp)
        middle = 0.5 * (z_hi + z_lo)  # nearer the lower side than this: the ray reached it
        n_rows, n_cols = rows_z.shape
        y0 = self._sheet_y0(x[cand])
        found = np.zeros(len(cand), dtype=bool)
        for d in range(1, MAX_PROOF_FRAMES + 1):
            live = np.flatnonzero(~found)
            if not live.size:
                break
            r = f_h[live] + d * step[live] - f_first
            inside = (r >= 0) & (r < n_rows)
            found[live[~inside]] = True  # past the frames at hand: the frame next to the higher sample
            live, r = live[inside], r[inside]
            with np.errstate(invalid="ignore"):
                went_on = rows_z[r, col[live]] >= middle[live]
            found[live[went_on]] = True
            live, r = live[~went_on], r[~went_on]
            reached = np.zeros(len(live), dtype=bool)
            for fraction, side in itertools.product((0.5, 1.0), (-1, 0, 1)):
                c = col[live] + np.rint(fraction * (land[live] - col[live])).astype(np.intp) + side
                ok = (c >= 0) & (c < n_cols)
                with np.errstate(invalid="ignore"):
                    reached[ok] |= rows_z[r[ok], c[ok]] < middle[live[ok]]
            found[live[reached]] = True
            sweep[cand[live[reached]]] = y0[live[reached]] + travel[r[reached]]
        return sweep

    def _between_agree(self, g, key, z, frame, joined, h_lo, h_hi, travel, f_first, c_first) -> np.ndarray:
        """Per neighbour pair of a column: False where a frame between them saw something in that column (a
        sample out of the pair's order along y), or round it (a dropout of its profile), that disagrees with
        the surface the pair would join.

        A surface through the two samples meets the between frame's sheet at a height found along the
        chord by the sheets' travel; that frame saw a height there (h_lo = h_hi), or the surface on both
        sides of its dropout at heights from h_lo to h_hi: a surface joining the pair passes within them
        (widened by three noise steps and half their spread, for a curved surface). A chord from a top down
        to the belt beyond its rim, across a frame that saw the top in or beside the column, is a step.
        """
        ok = np.ones(len(joined), dtype=bool)
        apart = frame[1:] - frame[:-1]
        # only a chord that changes height beyond noise can be a step (as in join.chord_joins)
        cand = np.flatnonzero(joined & (np.abs(apart) >= 2) & (np.abs(np.diff(z)) > 3.0 * self.noise_z))
        if not cand.size:
            return ok
        col = g[cand].astype(np.intp)
        x = self.grid_x[col]
        foot_a = key[cand] - self.sheet_s * z[cand]
        foot_b = key[cand + 1] - self.sheet_s * z[cand + 1]
        f_lo = np.minimum(frame[cand], frame[cand + 1]).astype(np.intp)
        f_hi = np.maximum(frame[cand], frame[cand + 1]).astype(np.intp)
        y0 = self._sheet_y0(x)
        for d in range(1, int(min(np.max(f_hi - f_lo), 64))):
            f = f_lo + d
            live = f < f_hi
            r, c = f[live] - f_first, col[live] - c_first
            lo, hi = h_lo[r, c].astype(np.float64), h_hi[r, c].astype(np.float64)
            hole = np.isfinite(lo)
            if not hole.any():
                continue
            i = np.flatnonzero(live)[hole]
            lo, hi = lo[hole], hi[hole]
            foot = y0[i] + travel[r[hole]]
            with np.errstate(invalid="ignore", divide="ignore"):
                t = (foot - foot_a[i]) / (foot_b[i] - foot_a[i])
            t = np.clip(np.nan_to_num(t, nan=0.5), 0.0, 1.0)
            z_at = z[cand[i]] + t * (z[cand[i] + 1] - z[cand[i]])
            with np.errstate(invalid="ignore"):
                margin = 3.0 * self.noise_z + 0.5 * np.where(np.isfinite(hi), hi - lo, 0.0)
            bad = (z_at < lo - margin) | (z_at > hi + margin)
            ok[cand[i[bad]]] = False
        return ok

    def profile_spans(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(encoders, y on the x grid, z on the x grid), one row a profile (read-only views that never change),
        for parts' encoder spans, rims and flanks."""
        rows = self._rows
        return rows.view("encoder"), rows.view("y"), rows.view("z")

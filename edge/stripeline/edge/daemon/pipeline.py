"""The daemon's view of the laser pipeline (issue 2's ScanBuilder + parts inspection): frames in, cut parts out."""

from __future__ import annotations

import threading

import numpy as np

from ..calibration import Calibration
from ..laser.scan import ScanBuilder
from ..learn.classifier import build_classifier
from ..parts.inspect import inspect_heightmap
from ..parts.recipe import Recipe


class LaserPipeline:
    """`add_frame(image, encoder)` -> the profile's heights (mm, NaN unseen) on the map's x grid;
    `cut(start, end)` -> every part the laser saw between those counts: [(record, patch, hm_meta)];
    `forget_before(count)` frees profiles no window needs any more; `reload(recipe)` swaps the recipe."""

    def __init__(self, calibration: Calibration, recipe_path=None, height_threshold_mm: float = 0.5,
                 max_part_height_mm: float = 40.0) -> None:
        self.calibration = calibration
        self.builder = ScanBuilder(calibration)
        self.height_threshold_mm = height_threshold_mm
        mpc = calibration.mm_per_count
        # The sheet is inclined: a part's top at height h is lit |dy/dz| * h away (along the belt) from where
        # its foot is, so a window is complete only that many counts after its end has reached the laser.
        n = self.builder.triangulator.belt_map.rotation @ calibration.laser_plane.normal
        lean = float(n[2] / n[1])                             # map y of a lit point per mm of its height
        # lean > 0: a top is lit ahead of its foot, so once the sheet's foot has passed a stretch of belt,
        # nothing on it can be lit again; lean < 0: tops are lit later, so wait for the tallest possible
        self.tops_lit_later = lean < 0
        self.ready_delay_counts = int(np.ceil(abs(lean) * max_part_height_mm / mpc))
        self._lock = threading.Lock()   # reload comes from a Zenoh command thread
        self.reload(recipe_path)

    @property
    def min_padding_counts(self) -> int:
        """Window padding that keeps a whole part plus its patch border inside the cut (segment padding)."""
        pad_mm = self.recipe.segmentation.padding_mm + 2 * self.builder.pitch
        return int(np.ceil(pad_mm / self.calibration.mm_per_count))

    def reload(self, recipe_path=None) -> None:
        recipe = Recipe.load(recipe_path) if recipe_path else Recipe.default()
        classifier = build_classifier(recipe)
        with self._lock:
            self.recipe, self.classifier = recipe, classifier

    def current(self):
        """(recipe, classifier) now, as one pair (reload swaps them from a command thread)."""
        with self._lock:
            return self.recipe, self.classifier

    def head_settings(self):
        """The recipe's [heads]: which head names the class, and the agreement tolerances."""
        return self.recipe.heads

    def add_frame(self, image: np.ndarray, encoder: int):
        return self.builder.add_frame(image, encoder)

    @staticmethod
    def live(profile) -> np.ndarray:
        """The profile's heights (mm, NaN unseen) for the live view."""
        return profile.z

    def part_spans(self, profile, gap_counts: int) -> list[tuple[int, int]]:
        """Where this profile's high points lie on the belt, as count ranges (the count at which that belt
        spot crosses the laser line); points further apart than `gap_counts` are separate parts. Empty when
        nothing stands above the height threshold (a few columns, not one speckle)."""
        with np.errstate(invalid="ignore"):
            high = profile.z > max(self.height_threshold_mm, self.recipe.segmentation.threshold_mm)
        if np.count_nonzero(high) < 3:
            return []
        counts = np.sort(profile.y[high] / self.builder.y_of_encoder(1))
        breaks = np.flatnonzero(np.diff(counts) > gap_counts)
        lo = np.concatenate([[0], breaks + 1])
        hi = np.concatenate([breaks, [len(counts) - 1]])
        return [(int(np.floor(counts[a])), int(np.ceil(counts[b]))) for a, b in zip(lo, hi) if b - a >= 2]

    def clear_of(self, profile, start: int, end: int) -> bool:
        """True when this profile sees nothing above the height threshold on the belt stretch [start, end]
        (counts at which that stretch crosses the laser line)."""
        with np.errstate(invalid="ignore"):
            high = profile.z > max(self.height_threshold_mm, 0.5)
        if not high.any():
            return True
        counts = profile.y[high] / self.builder.y_of_encoder(1)
        return int(np.count_nonzero((counts >= start) & (counts <= end))) < 3

    def cut(self, start: int, end: int) -> list[tuple[dict, np.ndarray, dict]]:
        b = self.builder
        if not b.encoders:
            return []
        y0, y1 = sorted((b.y_of_encoder(start), b.y_of_encoder(end)))
        # only the columns the window's parts stand in, with room for their rims and patches (issue 16)
        hm = b.heightmap(y0, y1, columns=b.part_columns(y0, y1, above_mm=CUT_ABOVE_MM, margin_mm=CUT_MARGIN_MM))
        fill_frame_gaps(hm, *b.profile_spans())
        with self._lock:
            recipe, classifier = self.recipe, self.classifier
        parts = inspect_heightmap(hm, recipe, classifier, profiles=b.profile_spans(), sheet_s=b.sheet_s)
        # a region cut off by the window's edge is a neighbour's sliver (windows are padded); keep whole ones
        whole = [p for p in parts if p.region.rows.start > 0 and p.region.rows.stop < hm.z.shape[0]]
        if parts and not whole:
            whole = [max(parts, key=lambda p: p.record.get("footprint_mm2", 0.0))]
        parts = whole
        out = []
        for part in parts:
            record = dict(part.record)
            record.pop("id", None)          # the store gives the station-wide unique id
            record["recipe"] = recipe.name
            # the count at which the footprint's centroid crosses the laser line (belt level): where the
            # diverter must act, whatever the sheet's lean made the profiles' own counts
            record["centre_count"] = int(round(part.record["centroid_mm"][1] / b.y_of_encoder(1)))
            meta = {"pitch_mm": list(part.pitch_mm), "origin_mm": list(part.origin_mm),
                    "units": "mm above the belt", "frame": "belt-fixed map frame (docs/laser.md)"}
            out.append((record, np.asarray(part.patch, np.float32), meta))
        return out

    def forget_before(self, count: int) -> int:
        """Free profiles before `count`, keeping what a tall part's leaning stripe still needs."""
        return self.builder.drop_before(self.builder.y_of_encoder(count - self.ready_delay_counts))


# The cut maps the columns where profiles saw something above CUT_ABOVE_MM, CUT_MARGIN_MM wider each way
# (a rim down to the segmentation's edge level, the patch's padding); the belt beyond stays unmapped (NaN).
CUT_ABOVE_MM = 1.0
CUT_MARGIN_MM = 8.0

# A gap between two profiles wider than this many typical frame spacings is frames that never came (dropped).
GAP_FRAMES = 2.0
# Across the gap, two samples are one surface (filled linearly) when they rise no steeper than this: a top
# (the steep-slope class is ~30 deg) is bridged, a side wall, an edge or a shadow's border is left unknown.
MAX_SURFACE_SLOPE = float(np.tan(np.radians(50.0)))
MAX_FILL_MM = 30.0     # a wider gap of missing frames stays unknown (NaN): too much of the part unseen


def fill_frame_gaps(hm, encoders, rows_y, rows_z) -> int:
    """Fill the height map's cells between two CONSECUTIVE profiles that dropped frames left far apart (in
    place; returns the cells filled). A dropped frame is a gap in the map, not a part's edge: left NaN it would
    cut one part in two. Only where no profile at all was taken in between (a shadow or an unseen side has
    profiles there that saw nothing, and stays NaN), per map column, linearly, and only across a surface
    (no steeper than MAX_SURFACE_SLOPE; a step stays NaN). Gaps wider than MAX_FILL_MM stay unknown."""
    e = np.asarray(encoders, dtype=np.float64)
    if len(e) < 3:
        return 0
    d = np.diff(e)
    forward = d[d > 0]
    if not forward.size:
        return 0
    typical = float(np.median(forward))
    z = hm.z
    n_y, n_x = z.shape
    if n_x != len(rows_y[0]):
        return 0                      # a map on another grid than the profiles: nothing to pair up
    pitch_y = hm.pitch[1]
    filled = 0
    for i in np.flatnonzero(d > GAP_FRAMES * typical):
        ya, yb, za, zb = rows_y[i], rows_y[i + 1], rows_z[i], rows_z[i + 1]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(ya) & np.isfinite(yb) & np.isfinite(za) & np.isfinite(zb) & (yb > ya) \
                & (yb - ya <= MAX_FILL_MM) & (np.abs(zb - za) <= MAX_SURFACE_SLOPE * (yb - ya))
        if not ok.any():
            continue
        cols = np.flatnonzero(ok)
        r0 = max(0, int(np.floor((np.min(ya[cols]) - hm.y0) / pitch_y)))
        r1 = min(n_y - 1, int(np.ceil((np.max(yb[cols]) - hm.y0) / pitch_y)))
        if r1 < r0:
            continue
        y = hm.y0 + pitch_y * np.arange(r0, r1 + 1)[:, None]            # rows x 1
        a, b, za_c, zb_c = ya[cols][None], yb[cols][None], za[cols][None], zb[cols][None]
        inside = (y > a) & (y < b)
        frac = (y - a) / (b - a)
        value = za_c + frac * (zb_c - za_c)
        block = z[r0:r1 + 1, cols]
        fill = inside & np.isnan(block)
        block[fill] = value[fill]
        z[r0:r1 + 1, cols] = block
        filled += int(fill.sum())
    return filled

"""Height map -> inspected parts: segment, measure, classify, decide; one dict per part with the issue's fields.

`inspect_frames` is the whole offline loop (replay, training, the simulators, bench, tests): frames with
their encoder counts -> ScanBuilder -> height map -> inspected parts. The daemon cuts its height maps by
encoder window instead and calls `inspect_heightmap` itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..calibration import Calibration
from ..laser.scan import HeightMap, ScanBuilder, ScanParams
from .classifier import decide
from .measure import measure
from .recipe import Recipe
from .segment import Region, segment

PART_FIELDS = ("id", "class", "decision", "max_height_mm", "mean_height_mm", "top_range_mm", "slope_deg", "volume_mm3",
               "footprint_mm2", "centroid_mm", "encoder_span", "probability", "model_id", "failed_limits")
# How the top was measured: in scan.json beside each part's published fields (not in the part message).
FIT_FIELDS = ("top_model", "max_height_sd_mm", "top_range_sd_mm", "top_rms_mm", "flank_area_mm2", "flank_volume_mm3",
              "flank_area_sd_mm2")
BATCH = 16  # frames per extraction batch: spreads numpy's per-call cost, keeps a batch's memory small


@dataclass
class InspectedPart:
    """A part's record (`record`, the published dict), its height-map patch (NaN unseen) and where it lies."""

    record: dict
    patch: np.ndarray
    pitch_mm: tuple[float, float]
    region: Region
    origin_mm: tuple[float, float]  # map (x, y) of the patch's cell [0, 0]
    fit: dict | None = None  # FIT_FIELDS: the top's model ("plane" | "robust") and the uncertainties


@dataclass
class Scan:
    """A whole reconstructed scan: the builder (its profiles), the height map over all of it, its parts."""

    builder: ScanBuilder
    heightmap: HeightMap
    parts: list[InspectedPart]


def encoder_span(region: Region, heightmap: HeightMap, encoders, rows_y, rows_z, threshold_mm: float) -> list[int]:
    """First and last encoder count of the profiles that saw this part (height above threshold on it)."""
    ys = heightmap.ys[region.rows]
    y_lo, y_hi = ys[0], ys[-1]
    c0, c1 = region.cols.start, region.cols.stop
    if not len(rows_y):
        return [0, 0]
    # all profiles at once (one comparison over the region's columns, not a loop of small ones: issue 16's part
    # end); ScanBuilder.profile_spans gives 2-D rows, so these are views
    y, z = np.asarray(rows_y)[:, c0:c1], np.asarray(rows_z)[:, c0:c1]
    with np.errstate(invalid="ignore"):
        on = ((z > threshold_mm) & (y >= y_lo) & (y <= y_hi)).any(axis=1)
    hits = np.asarray(encoders)[on]
    return [int(hits.min()), int(hits.max())] if hits.size else [0, 0]


def segment_seen(heightmap: HeightMap, params) -> list[Region]:
    """parts.segment.segment over the columns the map has anything in (a part end's map is its parts' columns,
    the rest NaN: issue 16), widened by the segmentation's own reach so each region is the whole map's."""
    seen = np.flatnonzero(np.isfinite(heightmap.z).any(axis=0))
    n_x = heightmap.z.shape[1]
    if not seen.size:
        return []
    px, py = heightmap.pitch
    # a region's box padding and the gap merging's dilation reach this far beyond a cell; NaN cells are
    # belt to the segmentation, so columns beyond that change nothing
    aside = int(np.ceil(params.padding_mm / px)) + int(round(params.gap_mm / 2 / min(px, py))) + 2
    c0, c1 = max(0, int(seen[0]) - aside), min(n_x, int(seen[-1]) + 1 + aside)
    if c0 == 0 and c1 == n_x:
        return segment(heightmap, params)
    part = HeightMap(heightmap.z[:, c0:c1], heightmap.x0 + c0 * px, heightmap.y0, heightmap.pitch)
    regions = segment(part, params)
    return [Region(r.rows, slice(r.cols.start + c0, r.cols.stop + c0), r.mask, r.carried) for r in regions]


def inspect_heightmap(heightmap: HeightMap, recipe: Recipe, classifier, profiles=None, first_id: int = 1, *,
                      sheet_s: float | None = None) -> list[InspectedPart]:
    """Every part in the height map, in the order they reached the laser.

    classifier: what names each part (parts.classifier.RulesClassifier, or what
    stripeline.edge.learn.classifier.build_classifier(recipe) gives for the recipe's `classifier` key).
    profiles: (encoders, rows_y, rows_z) from ScanBuilder.profile_spans() for encoder spans; with sheet_s
    (ScanBuilder.sheet_s) also for a curved top's unseen flank (parts.flank).
    """
    out = []
    for n, region in enumerate(segment_seen(heightmap, recipe.segmentation)):
        m = measure(heightmap, region, profiles=profiles, sheet_s=sheet_s, edge_mm=recipe.segmentation.edge_mm)
        patch = region.patch(heightmap).copy()
        result = classifier.classify(m, patch, heightmap.pitch)
        span = (encoder_span(region, heightmap, *profiles, recipe.segmentation.threshold_mm) if profiles is not None else [0, 0])
        record = {
            "id": first_id + n,
            "class": result.class_name,
            "decision": decide(recipe, m, result),
            **{k: m[k] for k in PART_FIELDS if k in m},
            "encoder_span": span,
            "probability": float(result.probability),
            "model_id": result.model_id,
            "failed_limits": recipe.limit_failures(m, result.class_name),   # why it fails, for the dashboard
        }
        record = {k: record[k] for k in PART_FIELDS}
        origin = (float(heightmap.xs[region.cols.start]), float(heightmap.ys[region.rows.start]))
        fit = {k: m[k] for k in FIT_FIELDS if k in m}
        out.append(InspectedPart(record, patch, heightmap.pitch, region, origin, fit))
    return out


def inspect_frames(frames, calibration: Calibration, recipe: Recipe, classifier, *, params: ScanParams = ScanParams(),
                   on_profiles=None) -> Scan:
    """Reconstruct a whole scan and inspect its parts.

    frames: (image, encoder count) pairs in exposure order (any iterable: a recording, a renderer);
    on_profiles(profiles): called with each batch's profiles as they are made (point cloud, progress).
    """
    builder = ScanBuilder(calibration, params)
    images, encoders = [], []
    for image, encoder in frames:
        images.append(image)
        encoders.append(encoder)
        if len(images) == BATCH:
            _add(builder, images, encoders, on_profiles)
            images, encoders = [], []
    if images:
        _add(builder, images, encoders, on_profiles)
    heightmap = builder.heightmap()
    return Scan(builder, heightmap, inspect_heightmap(heightmap, recipe, classifier, profiles=builder.profile_spans(),
                                                      sheet_s=builder.sheet_s))


def _add(builder: ScanBuilder, images: list, encoders: list, on_profiles) -> None:
    profiles = builder.add_frames(np.stack(images), encoders)
    if on_profiles is not None:
        on_profiles(profiles)

"""Height map -> inspected parts: segment, measure, classify, decide; one dict per part with the issue's fields."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..laser.scan import HeightMap
from .classifier import decide
from .measure import measure
from .recipe import Recipe
from .segment import Region, segment

PART_FIELDS = ("id", "class", "decision", "max_height_mm", "mean_height_mm", "top_range_mm", "slope_deg", "volume_mm3",
               "footprint_mm2", "centroid_mm", "encoder_span", "probability", "model_id")


@dataclass
class InspectedPart:
    """A part's record (`record`, the published dict), its height-map patch (NaN unseen) and where it lies."""

    record: dict
    patch: np.ndarray
    pitch_mm: tuple[float, float]
    region: Region
    origin_mm: tuple[float, float]  # map (x, y) of the patch's cell [0, 0]


def encoder_span(region: Region, heightmap: HeightMap, encoders, rows_y, rows_z, threshold_mm: float) -> list[int]:
    """First and last encoder count of the profiles that saw this part (height above threshold on it)."""
    ys = heightmap.ys[region.rows]
    y_lo, y_hi = ys[0], ys[-1]
    c0, c1 = region.cols.start, region.cols.stop
    hits = []
    for encoder, y_row, z_row in zip(encoders, rows_y, rows_z):
        y, z = y_row[c0:c1], z_row[c0:c1]
        with np.errstate(invalid="ignore"):
            on = (z > threshold_mm) & (y >= y_lo) & (y <= y_hi)
        if on.any():
            hits.append(encoder)
    return [int(min(hits)), int(max(hits))] if hits else [0, 0]


def inspect_heightmap(heightmap: HeightMap, recipe: Recipe, classifier, profiles=None, first_id: int = 1) -> list[InspectedPart]:
    """Every part in the height map, in the order they reached the laser.

    classifier: what names each part (parts.classifier.RulesClassifier, or what
    stripeline.edge.learn.classifier.build_classifier(recipe) gives for the recipe's `classifier` key).
    profiles: (encoders, rows_y, rows_z) from ScanBuilder.profile_spans() for encoder spans.
    """
    out = []
    for n, region in enumerate(segment(heightmap, recipe.segmentation)):
        m = measure(heightmap, region)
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
        }
        record = {k: record[k] for k in PART_FIELDS}
        origin = (float(heightmap.xs[region.cols.start]), float(heightmap.ys[region.rows.start]))
        out.append(InspectedPart(record, patch, heightmap.pitch, region, origin))
    return out

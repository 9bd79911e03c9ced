"""The model file's contract: format tag, tensor names, opset, the feature order, and how its outputs are read.

Shared by the exporter, the runner and the NumPy reference; imports neither onnx nor the feature code.
"""

from __future__ import annotations

import numpy as np

# The runner refuses files whose `stripeline.format` differs: bump it when the contract changes.
# 2: the graph also outputs each feature's excursion, so the runner needs nothing but onnxruntime.
# 3: two shape features (curvature_mm, convexity) added; the envelope is on shape only (docs/classifier.md).
# 4: the features plane_share and on_plane_range_mm added (issue 17's second model: unknown on plane_share).
# 5: the top's fits read a regular sub-grid of at most 1,200 cells (issue 16: 2 ms a part); values moved a little.
FORMAT = "stripeline-part-classifier/5"
OPSET = 17
INPUT = "features"                      # float32 [N, F], F = len(FEATURE_NAMES)
OUTPUT_PROBABILITIES = "probabilities"  # float32 [N, C]: softmax over the classes
OUTPUT_NOVELTY = "novelty"              # float32 [N, C]: the largest excursion of a feature, per class
OUTPUT_EXCURSION = "excursion"          # float32 [N, C, F]: per class and feature, in tolerances (>1: outside)
OUTPUTS = (OUTPUT_PROBABILITIES, OUTPUT_NOVELTY, OUTPUT_EXCURSION)

# The order is part of the contract: a model records the names it was trained on and the runner refuses
# a model whose list differs (docs/classifier.md). stripeline.edge.learn.features computes them.
MEASUREMENT_FEATURES = (
    "max_height_mm",
    "mean_height_mm",
    "top_range_mm",
    "slope_deg",
    "volume_mm3",
    "footprint_mm2",
)
SHAPE_FEATURES = (
    "plane_range_mm",    # range of the top's best-fit plane over the whole footprint: the top's true spread,
                         # which top_range_mm (percentiles of an inset top) underestimates on steep tops
    "fill_ratio",        # mean height / 99th-percentile height: 1 for a flat prism, lower for slopes and domes
    "top_plane_rms_mm",  # robust RMS distance of the top from its best-fit plane: ~noise for planar tops
    "rect_fill",         # footprint / its minimum-area rectangle: pi/4 for a disc, 1 for a box
    "aspect_ratio",      # long side / short side of that rectangle
    "curvature_mm",      # range over the top of the quadratic part of a robust quadratic fit: ~0 for a plane,
                         # about the cap's height for a dome or a sphere, whatever the part's size or height
    "convexity",         # footprint / its convex hull: ~1 for every convex part, lower for two parts touching
    "plane_share",       # share of the inset top's cells on its largest plane (to noise level): ~1 for a
                         # planar top even with a mirror ghost over part of it, under 0.2 for a dome or a sphere
    "on_plane_range_mm", # range of that largest plane over the footprint cells on it: the top's spread as the
                         # pipeline reads a plane's, with a mirror ghost's cells (off the plane) left out
)
FEATURE_NAMES = MEASUREMENT_FEATURES + SHAPE_FEATURES


def accepted_classes(features: np.ndarray, probabilities: np.ndarray, novelty: np.ndarray,
                     min_probability: float, max_novelty: float) -> np.ndarray:
    """Per part, the index of the class the model names, or -1 for unknown.

    The most likely class counts if its probability is at least `min_probability` and the part lies inside
    that class's training envelope (novelty at most `max_novelty`); a part with a feature that is not
    finite is unknown whatever the graph made of it.
    """
    best = probabilities.argmax(axis=1)
    rows = np.arange(len(best))
    accepted = ((probabilities[rows, best] >= min_probability) & (novelty[rows, best] <= max_novelty)
                & np.isfinite(features).all(axis=1))
    return np.where(accepted, best, -1)

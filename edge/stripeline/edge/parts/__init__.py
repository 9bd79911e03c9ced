"""Parts on the belt: segmentation of the height map, measurements, recipe, classification and decision."""

from .classifier import Classification, RulesClassifier, build_classifier, decide
from .inspect import PART_FIELDS, inspect_heightmap
from .measure import measure
from .recipe import Recipe
from .segment import Region, SegmentParams, segment

__all__ = ["Classification", "RulesClassifier", "build_classifier", "decide", "PART_FIELDS", "inspect_heightmap",
           "measure", "Recipe", "Region", "SegmentParams", "segment"]

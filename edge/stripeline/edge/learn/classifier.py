"""The classifier a recipe asks for: its rules, or its ONNX model file run on each part's feature vector."""

from __future__ import annotations

import numpy as np

from ..parts.classes import UNKNOWN, Classification
from ..parts.classifier import RulesClassifier
from ..parts.recipe import Recipe
from .features import FeatureError, part_features
from .onnx_classifier import OnnxClassifier, Prediction


class ModelClassifier:
    """The pipeline's `classify(measurements, patch, pitch_mm)` with a model file made by `stripeline train`."""

    def __init__(self, path, *, recipe_classes=None) -> None:
        """recipe_classes: the recipe's class names; a model that answers other classes is refused."""
        self.model = OnnxClassifier(path, recipe_classes=recipe_classes)
        self.model_id = self.model.model_id

    def predict_part(self, measurements: dict, patch: np.ndarray, pitch_mm) -> Prediction:
        try:
            features = part_features(measurements, patch, pitch_mm)
        except FeatureError as exc:
            # A part the features cannot describe is still a part: it fails as unknown, with the reason.
            return Prediction(UNKNOWN, 0.0, "", float("inf"), str(exc))
        return self.model.predict(features[None, :])[0]

    def classify(self, measurements: dict, patch: np.ndarray, pitch_mm) -> Classification:
        prediction = self.predict_part(measurements, patch, pitch_mm)
        return Classification(prediction.class_name, prediction.probability, self.model_id)


def build_classifier(recipe: Recipe):
    """The classifier a recipe asks for: "rules" (default), or an ONNX model file answering the recipe's classes."""
    if recipe.classifier == "rules":
        return RulesClassifier(recipe)
    return ModelClassifier(recipe.model_path(), recipe_classes=[c.name for c in recipe.classes])

"""Classifiers behind one interface: the recipe's rules, or an ONNX model (stripeline.edge.learn) named by it.

`build_classifier(recipe).classify(measurements, patch, pitch_mm) -> Classification`; `decide` turns a
classification and the recipe's limits into pass/fail: unknown class or any broken limit fails.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .recipe import Recipe

UNKNOWN = "unknown"


@dataclass(frozen=True)
class Classification:
    class_name: str
    probability: float
    model_id: str


class RulesClassifier:
    """First class of the recipe whose bounds all hold; `unknown` if none. Probability 1 (rules are sure)."""

    def __init__(self, recipe: Recipe) -> None:
        self.recipe = recipe
        text = repr([(c.name, sorted((k, b.minimum, b.maximum) for k, b in c.bounds.items())) for c in recipe.classes])
        self.model_id = f"rules:{recipe.name}:{hashlib.sha1(text.encode()).hexdigest()[:8]}"

    def classify(self, measurements: dict, patch: np.ndarray | None = None, pitch_mm=None) -> Classification:
        for rule in self.recipe.classes:
            if rule.matches(measurements):
                return Classification(rule.name, 1.0, self.model_id)
        return Classification(UNKNOWN, 1.0, self.model_id)


def build_classifier(recipe: Recipe):
    """The classifier a recipe asks for: "rules" (default), or an ONNX model file (issue 7's runner)."""
    if recipe.classifier == "rules":
        return RulesClassifier(recipe)
    from ..learn.onnx_classifier import OnnxClassifier  # the learn package owns the ONNX runner

    return OnnxClassifier(recipe.model_path(), recipe_classes=[c.name for c in recipe.classes])


def decide(recipe: Recipe, measurements: dict, classification: Classification) -> str:
    if classification.class_name == UNKNOWN:
        return "fail"
    return "fail" if recipe.failed_limits(measurements, classification.class_name) else "pass"

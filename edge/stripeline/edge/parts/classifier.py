"""The recipe's rules as a classifier, and the pass/fail decision on any classifier's answer.

`RulesClassifier(recipe).classify(measurements, patch, pitch_mm) -> Classification`, the interface an ONNX
model's classifier (stripeline.edge.learn.classifier) shares; `decide` turns a classification and the
recipe's limits into pass/fail: unknown class or any broken limit fails.
"""

from __future__ import annotations

import hashlib

import numpy as np

from .classes import UNKNOWN, Classification
from .recipe import Recipe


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


def decide(recipe: Recipe, measurements: dict, classification: Classification) -> str:
    if classification.class_name == UNKNOWN:
        return "fail"
    return "fail" if recipe.failed_limits(measurements, classification.class_name) else "pass"

"""What a classifier answers for a part: a class name (or UNKNOWN), its probability and the model that said it."""

from __future__ import annotations

from dataclasses import dataclass

# The class of a part no class fits (rules) or the model is not sure of: it always fails. No recipe or
# model may name a class so.
UNKNOWN = "unknown"


@dataclass(frozen=True)
class Classification:
    class_name: str
    probability: float
    model_id: str

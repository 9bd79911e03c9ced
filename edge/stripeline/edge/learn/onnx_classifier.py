"""Runs a part model file with onnxruntime: validated and opened once at start-up, then one call per batch of parts.

Needs onnxruntime and NumPy only: stripeline.edge.learn.model_check reads the file first (size, ops,
shapes, the contract in its metadata), so onnxruntime only ever loads a small fixed graph; the graph
itself says how far each feature lies outside each class's envelope (for the reason a part is unknown). Feature vectors come from stripeline.edge.learn.features.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from ..parts.classes import UNKNOWN
from . import contract
from .model_check import MAX_MODEL_BYTES, ModelError, check_model_bytes

__all__ = ["ModelError", "OnnxClassifier", "Prediction"]


@dataclass(frozen=True)
class Prediction:
    """The model's answer for one part, before it becomes the pipeline's Classification."""

    class_name: str          # a trained class, or "unknown"
    probability: float       # softmax probability of the most likely trained class
    nearest_class: str       # that most likely class, also when the part came out unknown
    novelty: float           # excursion outside that class's training envelope (>1: outside)
    reason: str              # why unknown ("" when classified)


class OnnxClassifier:
    """`predict(features)` with a model file made by `stripeline train`."""

    def __init__(self, path, *, recipe_classes=None, threads: int = 1) -> None:
        """recipe_classes: the recipe's class names; a model that answers other classes is refused."""
        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"{self.path}: classifier model not found; set the recipe's classifier to \"rules\" "
                             f"or to an .onnx file made by `stripeline train`")
        size = self.path.stat().st_size
        if size > MAX_MODEL_BYTES:
            raise ModelError(f"{self.path}: {size} bytes is too big for a part classifier (at most "
                             f"{MAX_MODEL_BYTES}); rebuild it with `stripeline train`")
        data = self.path.read_bytes()
        # The graph and its contract are checked before onnxruntime parses it: a hostile graph (a Loop of
        # 10^12 iterations, a huge tensor) is refused here instead of hanging the station as it loads.
        summary = check_model_bytes(data, self.path)
        options = ort.SessionOptions()
        # One part at a time on an edge board: more threads only add hand-over cost.
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        try:
            self._session = ort.InferenceSession(data, sess_options=options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's InvalidProtobuf, InvalidArgument, InvalidGraph, Fail share no base
            raise ModelError(f"{self.path}: not a valid ONNX model ({type(exc).__name__}: {str(exc)[:200]}); "
                             f"the file may be truncated or corrupt: rebuild it with `stripeline train`") from None
        self.classes, self.min_probability, self.max_novelty = (summary.classes, summary.min_probability,
                                                                summary.max_novelty)
        if recipe_classes is not None and not set(self.classes) <= set(recipe_classes):
            raise ModelError(f"{self.path}: model classes {self.classes} are not all in the recipe's classes "
                             f"{list(recipe_classes)}; add them to the recipe or train a model on its classes")
        self.model_id = f"{self.path.stem}-{hashlib.sha256(data).hexdigest()[:12]}"
        self._check_signature()

    def _check_signature(self) -> None:
        """Run one part of zeros now, so a mismatched graph fails at start-up rather than on the first part."""
        inputs = self._session.get_inputs()
        names = [o.name for o in self._session.get_outputs()]
        if len(inputs) != 1 or inputs[0].name != contract.INPUT or names != list(contract.OUTPUTS):
            raise ModelError(f"{self.path}: graph inputs {[i.name for i in inputs]} / outputs {names} do not match "
                             f"[{contract.INPUT}] / {list(contract.OUTPUTS)}")
        n_features = len(contract.FEATURE_NAMES)
        try:
            outputs = self._session.run(None, {contract.INPUT: np.zeros((1, n_features), np.float32)})
        except Exception as exc:  # onnxruntime's shape errors (InvalidArgument, Fail)
            raise ModelError(f"{self.path}: model does not accept {n_features} features ({str(exc)[:200]})") from None
        expected = [(1, len(self.classes)), (1, len(self.classes)), (1, len(self.classes), n_features)]
        got = [o.shape for o in outputs]
        if got != expected:
            raise ModelError(f"{self.path}: model outputs {got} for one part, expected {expected} for classes "
                             f"{self.classes} and {n_features} features")

    def predict(self, features: np.ndarray) -> list[Prediction]:
        """Predictions for an (N, F) batch of feature vectors (contract.FEATURE_NAMES)."""
        x = np.ascontiguousarray(np.atleast_2d(features), dtype=np.float32)
        prob, novelty, excursion = self._session.run(None, {contract.INPUT: x})
        named = contract.accepted_classes(x, prob, novelty, self.min_probability, self.max_novelty)
        out = []
        for i, c in enumerate(prob.argmax(axis=1)):
            p, n = float(prob[i, c]), float(novelty[i, c])
            if named[i] >= 0:
                out.append(Prediction(self.classes[c], p, self.classes[c], n, ""))
            else:
                out.append(Prediction(UNKNOWN, p, self.classes[c], n, self._why_unknown(x[i], p, n, excursion[i, c], c)))
        return out

    def _why_unknown(self, x: np.ndarray, p: float, n: float, excursion: np.ndarray, c: int) -> str:
        """For the operator's log: what made the part unknown, the worst feature named with its value."""
        if not np.isfinite(x).all():
            return "a measurement is not finite"
        if n > self.max_novelty:
            j = int(excursion.argmax())
            return f"{contract.FEATURE_NAMES[j]}={float(x[j]):.3g} outside what the model saw for {self.classes[c]}"
        return f"probability {p:.2f} below {self.min_probability:.2f}"

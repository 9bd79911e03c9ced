"""Runs a part model file with onnxruntime: validated and opened once at start-up, then one call per part."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import StripelineError
from ..parts.classifier import Classification
from . import contract  # names only: onnx itself is imported when a model loads
from .features import FEATURE_NAMES, FeatureError, part_features

UNKNOWN = "unknown"


class ModelError(StripelineError):
    """A classifier model file is missing, corrupt or does not fit this station's features."""


@dataclass(frozen=True)
class Prediction:
    """The model's answer for one part, before it becomes the pipeline's Classification."""

    class_name: str          # a trained class, or "unknown"
    probability: float       # softmax probability of the most likely trained class
    nearest_class: str       # that most likely class, also when the part came out unknown
    novelty: float           # excursion outside that class's training envelope (>1: outside)
    reason: str              # why unknown ("" when classified)


class OnnxClassifier:
    """`classify(measurements, patch, pitch_mm)` with a model file made by `stripeline train`."""

    def __init__(self, path, *, recipe_classes=None, threads: int = 1) -> None:
        """recipe_classes: the recipe's class names; a model that answers other classes is refused."""
        import onnx
        import onnxruntime as ort
        from onnx import numpy_helper

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"{self.path}: classifier model not found; set the recipe's classifier to \"rules\" "
                             f"or to an .onnx file made by `stripeline train`")
        data = self.path.read_bytes()
        try:
            proto = onnx.load_model_from_string(data)
            onnx.checker.check_model(proto)
        except Exception as exc:  # onnx raises DecodeError, ValidationError and others for a bad file
            raise ModelError(f"{self.path}: not a valid ONNX model ({type(exc).__name__}: {str(exc)[:200]}); "
                             f"the file may be truncated or corrupt: rebuild it with `stripeline train`") from None
        meta = {prop.key: prop.value for prop in proto.metadata_props}
        self.classes, self.min_probability, self.max_novelty = self._read_contract(meta)
        if recipe_classes is not None and not set(self.classes) <= set(recipe_classes):
            raise ModelError(f"{self.path}: model classes {self.classes} are not all in the recipe's classes "
                             f"{list(recipe_classes)}; add them to the recipe or train a model on its classes")
        self.model_id = f"{self.path.stem}-{hashlib.sha256(data).hexdigest()[:12]}"
        tensors = {t.name: numpy_helper.to_array(t) for t in proto.graph.initializer}
        self._envelope = {k: tensors.get(k) for k in ("lower", "upper", "tolerance")}
        if any(v is None or v.shape != (len(self.classes), len(FEATURE_NAMES)) for v in self._envelope.values()):
            raise ModelError(f"{self.path}: envelope tensors missing or not ({len(self.classes)}, {len(FEATURE_NAMES)}); "
                             f"rebuild the model with `stripeline train`")

        options = ort.SessionOptions()
        # One part at a time on an edge board: more threads only add hand-over cost.
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        try:
            self._session = ort.InferenceSession(data, sess_options=options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own Fail/InvalidGraph types
            raise ModelError(f"{self.path}: onnxruntime cannot load the model ({str(exc)[:200]})") from None
        self._check_signature()

    def _read_contract(self, meta: dict):
        fmt = meta.get("stripeline.format")
        if fmt != contract.FORMAT:
            raise ModelError(f"{self.path}: not a stripeline part classifier (format {fmt!r}, expected "
                             f"{contract.FORMAT!r}); train one with `stripeline train`")
        try:
            classes = json.loads(meta["classes"])
            features = json.loads(meta["features"])
            min_probability = float(meta["min_probability"])
            max_novelty = float(meta["max_novelty"])
        except (KeyError, ValueError) as exc:
            raise ModelError(f"{self.path}: model metadata incomplete or malformed ({exc}); rebuild it with `stripeline train`") from None
        if list(features) != list(FEATURE_NAMES):
            missing = [f for f in FEATURE_NAMES if f not in features]
            extra = [f for f in features if f not in FEATURE_NAMES]
            detail = (f"missing {missing}" if missing else "") + (f" unknown {extra}" if extra else "") or "order differs"
            raise ModelError(f"{self.path}: model was trained on other features than this station computes "
                             f"({detail.strip()}); retrain it with `stripeline train`")
        if not classes or len(set(classes)) != len(classes) or UNKNOWN in classes:
            raise ModelError(f"{self.path}: model classes {classes!r} must be distinct names, none of them {UNKNOWN!r}")
        return [str(c) for c in classes], min_probability, max_novelty

    def _check_signature(self) -> None:
        """Run one part of zeros now, so a mismatched graph fails at start-up rather than on the first part."""
        inputs = self._session.get_inputs()
        names = [o.name for o in self._session.get_outputs()]
        if len(inputs) != 1 or inputs[0].name != contract.INPUT or names != [contract.OUTPUT_PROBABILITIES, contract.OUTPUT_NOVELTY]:
            raise ModelError(f"{self.path}: graph inputs {[i.name for i in inputs]} / outputs {names} do not match "
                             f"[{contract.INPUT}] / [{contract.OUTPUT_PROBABILITIES}, {contract.OUTPUT_NOVELTY}]")
        try:
            prob, novelty = self._session.run(None, {contract.INPUT: np.zeros((1, len(FEATURE_NAMES)), np.float32)})
        except Exception as exc:  # onnxruntime's shape errors
            raise ModelError(f"{self.path}: model does not accept {len(FEATURE_NAMES)} features ({str(exc)[:200]})") from None
        expected = (1, len(self.classes))
        if prob.shape != expected or novelty.shape != expected:
            raise ModelError(f"{self.path}: model outputs {prob.shape} and {novelty.shape} for one part, "
                             f"expected {expected} for classes {self.classes}")

    def predict(self, features: np.ndarray) -> list[Prediction]:
        """Predictions for an (N, F) batch of feature vectors."""
        x = np.ascontiguousarray(np.atleast_2d(features), dtype=np.float32)
        prob, novelty = self._session.run(None, {contract.INPUT: x})
        best = prob.argmax(axis=1)
        out = []
        for i, c in enumerate(best):
            p, n = float(prob[i, c]), float(novelty[i, c])
            reason = ""
            if not np.isfinite(x[i]).all():
                reason = "a measurement is not finite"
            elif n > self.max_novelty:
                worst = self._worst_feature(x[i], c)
                reason = f"{worst} outside what the model saw for {self.classes[c]}"
            elif p < self.min_probability:
                reason = f"probability {p:.2f} below {self.min_probability:.2f}"
            out.append(Prediction(UNKNOWN if reason else self.classes[c], p, self.classes[c], n, reason))
        return out

    def predict_part(self, measurements: dict, patch: np.ndarray, pitch_mm) -> Prediction:
        try:
            features = part_features(measurements, patch, pitch_mm)
        except FeatureError as exc:
            # A part the features cannot describe is still a part: it fails as unknown, with the reason.
            return Prediction(UNKNOWN, 0.0, "", float("inf"), str(exc))
        return self.predict(features[None, :])[0]

    def classify(self, measurements: dict, patch: np.ndarray, pitch_mm):
        """The pipeline's entry point: a Classification(class_name, probability, model_id)."""
        prediction = self.predict_part(measurements, patch, pitch_mm)
        return Classification(prediction.class_name, prediction.probability, self.model_id)

    def _worst_feature(self, x: np.ndarray, c: int) -> str:
        """Name and value of the feature furthest outside class c's envelope (for the operator's log)."""
        lower, upper, tolerance = (self._envelope[k][c] for k in ("lower", "upper", "tolerance"))
        excursion = np.maximum(np.maximum(lower - x, x - upper), 0) / tolerance
        j = int(excursion.argmax())
        return f"{FEATURE_NAMES[j]}={float(x[j]):.3g}"

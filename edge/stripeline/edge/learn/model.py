"""The part model: multinomial logistic regression on the top's spread plus a feature envelope on the top's shape, trained with numpy/scipy."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from .contract import FEATURE_NAMES, accepted_classes

# The softmax sees only what the class is defined on, the top's measured spread (the pipeline's
# top_range_mm, a robust statistic of its top), not how big or tall the part is, so a size it was not
# trained on cannot move the decision. plane_range_mm (the patch's plane fit) is left out: on a shiny part
# a mirror ghost over the top takes it to tens of millimetres, and on matte parts it added nothing.
CLASS_FEATURES = ("top_range_mm",)
# The probability below which a part is `unknown` is 1 / (number of classes) (train() sets it), which the
# most likely class always reaches: the model always names its most likely class. A class is a range of a
# measured spread, so a part near a border is one class or the other, never neither (its probability says
# how sure the model is); `unknown` is kept for shapes unlike every class, which the envelope finds.
# Beyond this many tolerances outside its class's envelope a part is `unknown` (see the envelope below).
MAX_NOVELTY = 1.0
# The envelope: per feature, the training min..max widened by a tolerance, on what kind of top a part has
# only, never its size, height, volume or tilt, which the class definition ignores (a 40 mm tall flat
# cylinder is flat, however tall the training parts were). Every class is a planar top, so the feature is
# the top's curvature (features.py: a plane's is hundredths of a millimetre at any size and tilt, a dome's or
# a sphere's is its sag, millimetres) and the range is one over all training parts (a range per class would
# only add each class's sampling luck; PER_CLASS_ENVELOPE may name features that want one).
# Not in it: top_plane_rms_mm (a shiny part's mirror ghost on its top raises it to millimetres on a planar
# top) and convexity (real footprints measure 0.86-0.99 with shadows and unseen strips, two discs touching
# 0.88: it does not separate them).
PER_CLASS_ENVELOPE: tuple[str, ...] = ()
ENVELOPE_FEATURES = ("curvature_mm",)
ENVELOPE_MARGIN = 0.25          # of the range's own width
ENVELOPE_STD_MARGIN = 0.5       # of the feature's robust standard deviation (1.4826 MAD) over all training parts
# The range runs from this quantile of the training parts to its complement, not min..max: a few training
# parts are measured wrong by the pipeline (a shiny part's mirror ghost over its top: curvature of tens of
# mm on a flat cylinder: 5-10 % of the shiny-inclusive set), and they must not stretch the envelope over
# every dome; the tolerance floor, not the quantile, sets how far beyond a plane a top may bend.
ENVELOPE_QUANTILE = 0.1
# Smallest tolerance: below it the renderer's noise would make the envelope tighter than a real sensor's
# (0.3 mm is a tenth of the smallest dome's sag seen).
ENVELOPE_FLOOR = {"curvature_mm": 0.3}
# Everything else is outside the envelope's reach (bounds -inf..inf).
ENVELOPE_SKIP = tuple(name for name in FEATURE_NAMES if name not in ENVELOPE_FEATURES)


@dataclass
class PartModel:
    """Everything the ONNX graph holds, as arrays (see export.py for the graph)."""

    classes: list[str]
    feature_names: list[str]
    class_features: list[str]
    mean: np.ndarray          # (K,) standardisation of the class features
    scale: np.ndarray         # (K,)
    weights: np.ndarray       # (K, C) on standardised features
    bias: np.ndarray          # (C,)
    lower: np.ndarray         # (C, F) envelope per class over all features
    upper: np.ndarray         # (C, F)
    tolerance: np.ndarray     # (C, F) how far outside [lower, upper] still counts as inside
    min_probability: float = 0.5
    max_novelty: float = MAX_NOVELTY
    provenance: dict = field(default_factory=dict)

    def predict(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """NumPy reference of the ONNX graph: (probabilities (N, C), novelty (N, C))."""
        features = np.atleast_2d(np.asarray(features, dtype=np.float64))
        idx = [self.feature_names.index(name) for name in self.class_features]
        logits = ((features[:, idx] - self.mean) / self.scale) @ self.weights + self.bias
        logits -= logits.max(axis=1, keepdims=True)
        prob = np.exp(logits)
        prob /= prob.sum(axis=1, keepdims=True)
        return prob, envelope_novelty(features, self.lower, self.upper, self.tolerance)

    def predicted_classes(self, features: np.ndarray) -> np.ndarray:
        """Per part, the index of the class the NumPy reference names, -1 for unknown (the contract's rule)."""
        features = np.atleast_2d(np.asarray(features, dtype=np.float64))
        prob, novelty = self.predict(features)
        return accepted_classes(features, prob, novelty, self.min_probability, self.max_novelty)


def envelope_novelty(features: np.ndarray, lower: np.ndarray, upper: np.ndarray, tolerance: np.ndarray) -> np.ndarray:
    """Per class, the largest excursion of any feature outside the class envelope, in tolerances (>1: outside)."""
    x = features[:, None, :]
    excursion = np.maximum(np.maximum(lower - x, x - upper), 0.0) / tolerance
    return excursion.max(axis=2)


def train(features: np.ndarray, labels: np.ndarray, classes: list[str], *,
          class_features=CLASS_FEATURES, l2: float = 1e-7, provenance: dict | None = None) -> PartModel:
    """Fit the model on (N, F) features and integer labels into `classes`; deterministic for given data."""
    features = np.asarray(features, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    n_classes = len(classes)
    if features.ndim != 2 or features.shape[1] != len(FEATURE_NAMES):
        raise ValueError(f"features must be (N, {len(FEATURE_NAMES)}), got {features.shape}")
    present = np.bincount(labels, minlength=n_classes)
    if (present == 0).any():
        absent = [c for c, k in zip(classes, present) if k == 0]
        raise ValueError(f"no training part of class {', '.join(absent)}; give examples of every class")
    if not np.isfinite(features).all():
        raise ValueError("training features hold NaN or infinity")

    idx = [FEATURE_NAMES.index(name) for name in class_features]
    x = features[:, idx]
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale[scale < 1e-9] = 1.0
    z = (x - mean) / scale
    onehot = np.eye(n_classes)[labels]
    k = z.shape[1]

    def loss(theta):
        w = theta[: k * n_classes].reshape(k, n_classes)
        b = theta[k * n_classes:]
        logits = z @ w + b
        logits -= logits.max(axis=1, keepdims=True)
        log_norm = np.log(np.exp(logits).sum(axis=1, keepdims=True))
        log_p = logits - log_norm
        value = -(onehot * log_p).sum() / len(z) + 0.5 * l2 * (w ** 2).sum()
        grad_logits = (np.exp(log_p) - onehot) / len(z)
        grad_w = z.T @ grad_logits + l2 * w
        grad_b = grad_logits.sum(axis=0)
        return value, np.concatenate([grad_w.ravel(), grad_b])

    result = minimize(loss, np.zeros(k * n_classes + n_classes), jac=True, method="L-BFGS-B",
                      options={"maxiter": 2000})
    weights = result.x[: k * n_classes].reshape(k, n_classes)
    bias = result.x[k * n_classes:]

    lower = np.tile(np.quantile(features, ENVELOPE_QUANTILE, axis=0), (n_classes, 1))
    upper = np.tile(np.quantile(features, 1 - ENVELOPE_QUANTILE, axis=0), (n_classes, 1))
    for name in PER_CLASS_ENVELOPE:
        j = FEATURE_NAMES.index(name)
        for c in range(n_classes):
            lower[c, j] = np.quantile(features[labels == c, j], ENVELOPE_QUANTILE)
            upper[c, j] = np.quantile(features[labels == c, j], 1 - ENVELOPE_QUANTILE)
    for name in ENVELOPE_SKIP:
        j = FEATURE_NAMES.index(name)
        lower[:, j], upper[:, j] = -np.inf, np.inf
    floor = np.array([ENVELOPE_FLOOR.get(name, 0.0) for name in FEATURE_NAMES])
    robust_std = 1.4826 * np.median(np.abs(features - np.median(features, axis=0)), axis=0)
    with np.errstate(invalid="ignore"):  # inf - inf on the skipped features: their tolerance is moot
        tolerance = np.nan_to_num(ENVELOPE_MARGIN * (upper - lower), nan=1.0, posinf=1.0) + ENVELOPE_STD_MARGIN * robust_std
    # A feature constant over the whole training set still needs a non-zero tolerance.
    tolerance = np.maximum(np.maximum(tolerance, floor), 1e-3 * np.abs(features).max(axis=0) + 1e-6)

    return PartModel(classes=list(classes), feature_names=list(FEATURE_NAMES), class_features=list(class_features),
                     mean=mean, scale=scale, weights=weights, bias=bias,
                     lower=lower, upper=upper, tolerance=tolerance, min_probability=1.0 / n_classes,
                     provenance=dict(provenance or {}))


def confusion_matrix(truth: np.ndarray, predicted: np.ndarray, n_classes: int) -> np.ndarray:
    """(n_classes, n_classes + 1) counts: rows are true classes, columns predicted ones, the last `unknown`."""
    matrix = np.zeros((n_classes, n_classes + 1), dtype=np.int64)
    for t, p in zip(truth, predicted):
        matrix[t, p if p >= 0 else n_classes] += 1
    return matrix

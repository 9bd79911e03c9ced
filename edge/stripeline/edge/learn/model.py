"""The part model: a softmax on the top's spread (on the recipe's class borders, its sharpness learned) plus a feature envelope on the top's shape, trained with numpy/scipy."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from .contract import FEATURE_NAMES, accepted_classes

# The softmax sees only what the class is defined on, the top's spread, read as on_plane_range_mm (the range
# of the top's largest plane over the footprint cells on it, features.py): the pipeline's top_range_mm and the
# least-squares plane_range_mm take a shiny part's mirror ghost into the spread (tens of millimetres on a flat
# cylinder), the largest plane leaves the ghost's cells out. Nothing says how big or tall the part is, so a
# size it was not trained on cannot move the decision.
CLASS_FEATURES = ("on_plane_range_mm",)
CLASS_QUANTITY = "top_range_mm"  # the recipe's name for the spread CLASS_FEATURES reads (its class borders)
# Without class borders (a recipe whose classes are not consecutive ranges of one spread), a plain softmax
# whose L2 weight is chosen by cross-validation on the training parts alone (the held-out log-loss of
# CV_FOLDS folds, fixed by the parts' order, which the seed fixes): the smallest-loss weight of L2_GRID. An
# unregularised fit on parts that the classes separate puts each border anywhere in the gap between the
# nearest training parts and its probabilities at 0 or 1; the cross-validated one sets how sharp a border
# is from how far measured spreads scatter round the true ones, which is what the probability should say.
L2_GRID = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1)
CV_FOLDS = 5
# With the recipe's class borders (train(borders=...): the classes are consecutive ranges of the class
# feature's quantity), the softmax is an adjacent-category one, logit(c+1) - logit(c) = s_c (x - b_c), whose
# borders b_c are the definition's and whose sharpness s_c per border is learned (L2 weight from
# SHARPNESS_L2_GRID by cross-validation on the training parts): how sure the model may be at a given
# distance from a border is what the training parts' measurement scatter says. Learning the borders too
# was tried (drawn to the definition's by a cross-validated pull): the fit moved them 0.2-0.4 mm on the
# sampling luck of a few dozen parts near each border (the measured spread's own bias there is 0.01-0.05 mm)
# and lost 7 of 55 near-border parts of the development set C against the definition's borders.
SHARPNESS_L2_GRID = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
TRIM_PROBABILITY = 0.02  # see _fit_adjacent
# The probability below which a part is `unknown` is 1 / (number of classes) (train() sets it), which the
# most likely class always reaches: the model always names its most likely class. A class is a range of a
# measured spread, so a part near a border is one class or the other, never neither (its probability says
# how sure the model is); `unknown` is kept for shapes unlike every class, which the envelope finds.
# Beyond this many tolerances outside its class's envelope a part is `unknown` (see the envelope below).
MAX_NOVELTY = 1.0
# The envelope: per feature, a training quantile range widened by a tolerance, on what kind of top a part
# has only, never its size, height, volume or tilt, which the class definition ignores (a 40 mm tall flat
# cylinder is flat, however tall the training parts were). Every class is a planar top, so the feature is
# plane_share, the share of the top on its largest plane (features.py): 0.85-1 on matte planar tops, 0.45 and
# up on shiny ones with a mirror ghost over part of the top, under 0.2 on every dome and sphere cap (their
# best plane holds a narrow band). Not in it: curvature_mm (a ghost over a shiny top bends the quadratic fit
# by millimetres, as much as a dome's sag: 13 planar parts unknown in set C with it), top_plane_rms_mm (the
# same), convexity (real footprints measure 0.86-0.99 with shadows and unseen strips, two discs touching
# 0.88: it does not separate them). The range is one over all training parts (a range per class would only
# add each class's sampling luck; PER_CLASS_ENVELOPE may name features that want one).
PER_CLASS_ENVELOPE: tuple[str, ...] = ()
ENVELOPE_FEATURES = ("plane_share",)
ENVELOPE_MARGIN = 0.25          # of the range's own width
ENVELOPE_STD_MARGIN = 0.5       # of the feature's robust standard deviation (1.4826 MAD) over all training parts
# The range runs from this quantile of the training parts to its complement, not min..max: a few training
# parts are measured wrong by the pipeline (a shiny part's ghost merged into its region), and they must not
# stretch the envelope over every dome; the tolerance floor, not the quantile, sets how little of a top may
# lie on one plane for it to be a planar top.
ENVELOPE_QUANTILE = 0.1
# Smallest tolerance: a top whose largest plane holds less than about a third of it (the 10th percentile of
# training tops, 0.93-0.94, less 0.6) is no planar top; a dome's holds under a fifth, a planar top with a ghost
# over it 0.45 and more (docs/classifier.md).
ENVELOPE_FLOOR = {"plane_share": 0.6}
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
          class_features=CLASS_FEATURES, l2: float | None = None, borders=None,
          provenance: dict | None = None) -> PartModel:
    """Fit the model on (N, F) features and integer labels into `classes`; deterministic for given data.

    borders: the recipe's len(classes) - 1 increasing borders between consecutive classes on the (single)
    class feature's quantity, or None; with them the softmax is the adjacent-category one on those borders
    (its sharpness learned), else a plain one with the L2 weight `l2` (None: chosen by cross-validation)."""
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
    if borders is not None:
        borders = np.asarray(borders, dtype=np.float64)
        if len(class_features) != 1 or borders.shape != (n_classes - 1,) or not (np.diff(borders) > 0).all():
            raise ValueError(f"class borders must be {n_classes - 1} increasing numbers on one class feature, "
                             f"got {borders.tolist()} for {list(class_features)}")
        at = (borders - mean[0]) / scale[0]
        sharp_l2 = choose_sharpness_l2(z[:, 0], labels, at)
        weights, bias = _adjacent_weights(_fit_adjacent(z[:, 0], labels, at, sharp_l2), at)
        provenance = {**(provenance or {}), "class_borders": borders.tolist(), "sharpness_l2": sharp_l2}
    else:
        if l2 is None:
            l2 = choose_l2(z, labels, n_classes)
        weights, bias = _fit_softmax(z, labels, n_classes, l2)
        provenance = {**(provenance or {}), "l2": l2}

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
                     provenance=dict(provenance))


def _fit_softmax(z: np.ndarray, labels: np.ndarray, n_classes: int, l2: float) -> tuple[np.ndarray, np.ndarray]:
    """(weights (K, C), bias (C,)) of the L2-penalised multinomial logistic regression on standardised z."""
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
    return result.x[: k * n_classes].reshape(k, n_classes), result.x[k * n_classes:]


def _fit_adjacent(z: np.ndarray, labels: np.ndarray, at: np.ndarray, sharp_l2: float) -> np.ndarray:
    """Sharpness s (C-1,) of the adjacent-category softmax on standardised z with borders `at`:
    logit(c) = sum over k < c of s_k (z - at_k), penalised by sharp_l2 x |s|^2."""
    n_borders = len(at)
    onehot = np.eye(n_borders + 1)[labels]
    lower = np.tril(np.ones((n_borders + 1, n_borders)), -1)  # lower[c, k] = 1 where k < c
    offset = z[:, None] - at[None, :]

    def loss(sharp):
        logits = (offset * sharp[None, :]) @ lower.T
        logits -= logits.max(axis=1, keepdims=True)
        log_p = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
        value = -(onehot * log_p).sum() / len(z) + sharp_l2 * (sharp ** 2).sum()
        tail = ((np.exp(log_p) - onehot) / len(z)) @ lower   # (N, C-1): d value / d (s_k (z - at_k))
        return value, (tail * offset).sum(axis=0) + 2 * sharp_l2 * sharp

    sharp = minimize(loss, np.full(n_borders, 5.0), jac=True, method="L-BFGS-B", options={"maxiter": 2000}).x
    # Once refitted without the parts the fit gives their true class under TRIM_PROBABILITY: a part measured
    # millimetres into the next class (a ghost merged into its top) says nothing about how sharp a border
    # is, but one such part would flatten it for every other part (under-confident probabilities).
    logits = (offset * sharp[None, :]) @ lower.T
    logits -= logits.max(axis=1, keepdims=True)
    prob = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    keep = prob[np.arange(len(z)), labels] >= TRIM_PROBABILITY
    if keep.all() or keep.sum() < 2 * (n_borders + 1):
        return sharp
    onehot, offset, z = onehot[keep], offset[keep], z[keep]
    return minimize(loss, sharp, jac=True, method="L-BFGS-B", options={"maxiter": 2000}).x


def _adjacent_weights(sharp: np.ndarray, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The adjacent-category softmax as the graph's (weights (1, C), bias (C,)) on standardised z."""
    weights = np.concatenate([[0.0], np.cumsum(sharp)])[None, :]
    bias = np.concatenate([[0.0], -np.cumsum(sharp * at)])
    return weights, bias


def choose_sharpness_l2(z: np.ndarray, labels: np.ndarray, at: np.ndarray) -> float:
    """The weight of SHARPNESS_L2_GRID with the least cross-validated Brier score (CV_FOLDS folds: part i in
    fold i mod CV_FOLDS); the larger weight on a tie. Brier, not log-loss: both reward calibrated
    probabilities, but one part measured into the wrong class costs log-loss without bound and would pick a
    blunt border for all the others."""
    folds = np.arange(len(z)) % CV_FOLDS
    best, best_loss = SHARPNESS_L2_GRID[-1], np.inf
    for sharp_l2 in SHARPNESS_L2_GRID:
        total = 0.0
        for f in range(CV_FOLDS):
            test = folds == f
            if not test.any() or test.all():
                continue
            w, b = _adjacent_weights(_fit_adjacent(z[~test], labels[~test], at, sharp_l2), at)
            logits = z[test, None] @ w + b
            logits -= logits.max(axis=1, keepdims=True)
            prob = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
            total += ((prob - np.eye(len(at) + 1)[labels[test]]) ** 2).sum()
        if total <= best_loss + 1e-9:
            best, best_loss = float(sharp_l2), total
    return best


def choose_l2(z: np.ndarray, labels: np.ndarray, n_classes: int) -> float:
    """The weight of L2_GRID with the least cross-validated log-loss (CV_FOLDS folds: part i in fold i mod
    CV_FOLDS); the larger weight on a tie. A fold without every class is fitted all the same (its missing
    class gets what the penalty leaves it)."""
    folds = np.arange(len(z)) % CV_FOLDS
    best, best_loss = L2_GRID[-1], np.inf
    for l2 in L2_GRID:
        total = 0.0
        for f in range(CV_FOLDS):
            test = folds == f
            if not test.any() or test.all():
                continue
            w, b = _fit_softmax(z[~test], labels[~test], n_classes, l2)
            logits = z[test] @ w + b
            logits -= logits.max(axis=1, keepdims=True)
            log_p = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
            total -= log_p[np.arange(test.sum()), labels[test]].sum()
        if total <= best_loss + 1e-9:
            best, best_loss = l2, total
    return float(best)


def confusion_matrix(truth: np.ndarray, predicted: np.ndarray, n_classes: int) -> np.ndarray:
    """(n_classes, n_classes + 1) counts: rows are true classes, columns predicted ones, the last `unknown`."""
    matrix = np.zeros((n_classes, n_classes + 1), dtype=np.int64)
    for t, p in zip(truth, predicted):
        matrix[t, p if p >= 0 else n_classes] += 1
    return matrix

"""Training run: labelled parts -> seeded held-out split -> model -> accuracy and confusion matrix report."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .contract import FEATURE_NAMES, FORMAT
from .model import CLASS_QUANTITY, PartModel, confusion_matrix, train
from ..parts.classes import UNKNOWN


@dataclass
class LabelledPart:
    """One reconstructed part with its ground-truth class (from truth.json or a labels file)."""

    features: np.ndarray    # FEATURE_NAMES vector
    label: str              # true class
    source: str             # "recording#part-id", to find the part again
    rules_class: str = ""   # what the recipe rules said, for the comparison in the report


def held_out_split(labels: list[str], fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) index arrays, stratified per class and fixed by the seed."""
    if not 0 < fraction < 1:
        raise ValueError(f"held-out fraction must lie between 0 and 1, got {fraction}")
    rng = np.random.default_rng(seed)
    labels = np.asarray(labels)
    train_idx, test_idx = [], []
    for name in sorted(set(labels)):
        members = np.flatnonzero(labels == name)
        rng.shuffle(members)
        n_test = int(round(fraction * len(members)))
        if len(members) >= 2:
            n_test = min(max(n_test, 1), len(members) - 1)
        else:
            n_test = 0
        test_idx.extend(members[:n_test])
        train_idx.extend(members[n_test:])
    return np.sort(np.asarray(train_idx, dtype=np.int64)), np.sort(np.asarray(test_idx, dtype=np.int64))


def class_borders(recipe, quantity: str = CLASS_QUANTITY) -> list[float] | None:
    """The recipe's borders between consecutive classes when every class is one range of `quantity` (the
    spread the model's class feature reads) and each class starts where the one before it ends; else None
    (the model then learns its own borders)."""
    borders = []
    for before, after in zip(recipe.classes, recipe.classes[1:]):
        if set(before.bounds) != {quantity} or set(after.bounds) != {quantity}:
            return None
        if not math.isfinite(before.bounds[quantity].maximum) or before.bounds[quantity].maximum != after.bounds[quantity].minimum:
            return None
        borders.append(float(before.bounds[quantity].maximum))
    return borders if len(recipe.classes) > 1 else None


def fit(parts: list[LabelledPart], classes: list[str], *, seed: int, held_out: float,
        provenance: dict, borders=None) -> tuple[PartModel, dict]:
    """Train on the training split, evaluate on the held-out one; the report holds every figure.
    borders: the recipe's class borders (class_borders) or None."""
    unknown_labels = sorted({p.label for p in parts} - set(classes))
    if unknown_labels:
        raise ValueError(f"parts labelled {unknown_labels} are not among the classes {classes}")
    labels = [p.label for p in parts]
    train_idx, test_idx = held_out_split(labels, held_out, seed)
    x = np.stack([p.features for p in parts]).astype(np.float64)
    y = np.array([classes.index(label) for label in labels])
    model = train(x[train_idx], y[train_idx], classes, borders=borders, provenance=provenance)
    report = {"classes": classes, "seed": seed, "train_parts": int(len(train_idx)),
              "held_out_parts": int(len(test_idx)), "provenance": provenance}
    if len(test_idx):
        report["model"] = evaluate(model, x[test_idx], y[test_idx])
        rules = [p.rules_class for p in (parts[i] for i in test_idx)]
        if all(rules):
            predicted = np.array([classes.index(r) if r in classes else -1 for r in rules])
            report["rules"] = _scores(y[test_idx], predicted, len(classes))
        report["misclassified"] = [
            {"source": parts[i].source, "truth": parts[i].label, "model": name}
            for i, name in zip(test_idx, report["model"]["predicted"]) if name != parts[i].label]
    return model, report


def evaluate(model: PartModel, x: np.ndarray, y: np.ndarray) -> dict:
    """Accuracy (unknown counts as wrong) and confusion matrix, with the NumPy reference of the graph."""
    predicted = model.predicted_classes(x)
    scores = _scores(y, predicted, len(model.classes))
    scores["predicted"] = [model.classes[p] if p >= 0 else UNKNOWN for p in predicted]
    return scores


def _scores(y: np.ndarray, predicted: np.ndarray, n_classes: int) -> dict:
    return {"accuracy": float(np.mean(predicted == y)) if len(y) else float("nan"),
            "confusion": confusion_matrix(y, predicted, n_classes).tolist()}


def format_report(report: dict) -> str:
    """The report as the terminal shows it."""
    classes = report["classes"]
    lines = [f"trained on {report['train_parts']} parts, held out {report['held_out_parts']} (seed {report['seed']})"]
    for who in ("model", "rules"):
        if who not in report:
            continue
        lines.append(f"{who}: held-out accuracy {100 * report[who]['accuracy']:.1f} %")
        width = max(len(c) for c in classes + [UNKNOWN, "truth \\ said"]) + 1
        lines.append("  " + "truth \\ said".ljust(width) + "".join(c.rjust(width) for c in classes + [UNKNOWN]))
        for name, row in zip(classes, report[who]["confusion"]):
            lines.append("  " + name.ljust(width) + "".join(str(v).rjust(width) for v in row))
    for miss in report.get("misclassified", [])[:20]:
        lines.append(f"  wrong: {miss['source']} is {miss['truth']}, model said {miss['model']}")
    return "\n".join(lines)


def save_cache(path, key: dict, parts: list[LabelledPart]) -> None:
    """Store parts (features, labels, sources, rules' classes) with the key that produced them."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as handle:  # np.savez would append .npz to a name without it
        np.savez_compressed(
            handle, key=json.dumps(_stored_key(key), sort_keys=True),
            features=np.stack([p.features for p in parts]) if parts else np.zeros((0, len(FEATURE_NAMES)), np.float32),
            labels=np.array([p.label for p in parts]), sources=np.array([p.source for p in parts]),
            rules=np.array([p.rules_class for p in parts]))


def load_cache(path, key: dict) -> list[LabelledPart] | None:
    """The cached parts if `path` holds them for exactly this key (and these features), else None."""
    if path is None or not Path(path).is_file():
        return None
    try:
        stored, parts = read_cache(path)
    except (OSError, ValueError, KeyError):
        return None  # an unreadable cache is rebuilt, never trusted
    return parts if stored == _stored_key(key) else None


def _stored_key(key: dict) -> dict:
    """The key with the features' names and format: features computed by other code (an older contract.FORMAT)
    are never reused."""
    return {**key, "features": list(FEATURE_NAMES), "format": FORMAT}


def read_cache(path) -> tuple[dict, list[LabelledPart]]:
    """(key, parts) of a parts cache written by save_cache, whatever its key."""
    with np.load(path, allow_pickle=False) as data:
        key = json.loads(str(data["key"]))
        parts = [LabelledPart(f.astype(np.float32), str(label), str(source), str(rules))
                 for f, label, source, rules in zip(data["features"], data["labels"], data["sources"], data["rules"])]
    return key, parts

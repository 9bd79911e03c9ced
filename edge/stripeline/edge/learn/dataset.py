"""Labelled parts from scan recordings: reconstructed as `stripeline replay` does, labelled by truth or a file.

Labels come from DIR/labels.csv if present (header `id,class`, id as in the replay's scan.json, i.e. the
order the parts reached the laser), else from the renderer's DIR/truth.json (each detected part takes the
class of the true part nearest its centroid).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from ..calibration import Calibration
from ..errors import RecordingError, StripelineError
from ..recording import Recording
from ..parts.classifier import RulesClassifier
from ..parts.inspect import inspect_frames
from ..parts.recipe import Recipe
from .features import part_features
from .training import LabelledPart

MATCH_WITHIN_MM = 10.0


class TrainingError(StripelineError):
    """Training data or options that cannot give a model; the message says what to change."""


def recording_parts(rec_dir, recipe: Recipe, progress: bool = True) -> list[LabelledPart]:
    """Every labelled part of one recording (parts without a label are left out, with a note on stderr)."""
    rec_dir = Path(rec_dir)
    recording = Recording(rec_dir)
    calibration = Calibration.load(recording.calibration_path)
    given = read_labels(rec_dir / "labels.csv") if (rec_dir / "labels.csv").is_file() else None
    if given is not None:  # check the file before the slow reconstruction
        check_labels(rec_dir / "labels.csv", given.values(), [c.name for c in recipe.classes])
    frames = ((image, record.encoder) for record, image in recording.iter_frames())
    parts = inspect_frames(frames, calibration, recipe, RulesClassifier(recipe)).parts
    labels = given if given is not None else _truth_labels(rec_dir, recording, calibration, parts)
    out = []
    for part in parts:
        label = labels.get(part.record["id"])
        if label is None:
            if progress:
                print(f"train: {rec_dir} part {part.record['id']} has no label; left out", file=sys.stderr)
            continue
        out.append(LabelledPart(part_features(part.record, part.patch, part.pitch_mm), label,
                                f"{rec_dir}#{part.record['id']}", part.record["class"]))
    if progress:
        print(f"train: {rec_dir}: {len(out)} labelled parts", file=sys.stderr, flush=True)
    return out


def check_labels(where, labels, classes) -> None:
    """Every label must be a class of the recipe, and every class needs two examples."""
    labels = list(labels)
    strangers = sorted(set(labels) - set(classes))
    if strangers:
        raise TrainingError(f"{where}: labels {strangers} are not classes of the recipe ({classes}); "
                            f"fix the labels or add the classes to the recipe")
    missing = [c for c in classes if labels.count(c) < 2]
    if missing:
        raise TrainingError(f"{where}: class(es) {missing} have fewer than 2 labelled parts; "
                            f"a model needs examples of every class")


def _truth_labels(rec_dir: Path, recording: Recording, calibration: Calibration, parts) -> dict[int, str]:
    truth = recording.truth()
    if truth is None:
        raise RecordingError(f"{rec_dir}: no labels: add labels.csv (header id,class; ids as in the replay's "
                             f"scan.json) or a renderer's truth.json")
    try:
        offset = float(truth["start_count"]) * float(truth.get("mm_per_count", calibration.mm_per_count))
        truths = [(p["class"], float(p["centroid_mm"][0]), float(p["centroid_mm"][1]) + offset) for p in truth["parts"]]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise RecordingError(f"{rec_dir / 'truth.json'}: expected start_count and parts with class and "
                             f"centroid_mm ({exc!r})") from None
    centres = [(x, y) for _, x, y in truths]
    labels = {}
    for part in parts:
        nearest = nearest_within(part.record["centroid_mm"], centres)
        if nearest is not None:
            labels[part.record["id"]] = truths[nearest][0]
    return labels


def nearest_within(point, centres, within_mm: float = MATCH_WITHIN_MM) -> int | None:
    """Index of the centre (x, y mm) nearest `point`, or None when none lies within `within_mm`: how a
    detected part is paired with the true part it shows."""
    if len(centres) == 0:
        return None
    distance = np.hypot(*(np.asarray(centres, float) - np.asarray(point, float)).T)
    nearest = int(distance.argmin())
    return nearest if distance[nearest] < within_mm else None


def read_labels(path: Path) -> dict[int, str]:
    """{part id: class} from a labels.csv; errors name the row."""
    out: dict[int, str] = {}
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        header = [h.strip() for h in next(reader, [])]
        if header != ["id", "class"]:
            raise RecordingError(f"{path}: row 1: header must be id,class, got {','.join(header)!r}")
        for row_number, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != 2 or not row[1].strip():
                raise RecordingError(f"{path}: row {row_number}: expected id,class, got {','.join(row)!r}")
            try:
                part_id = int(row[0])
            except ValueError:
                raise RecordingError(f"{path}: row {row_number}: part id must be a whole number, got {row[0]!r}") from None
            if part_id in out:
                raise RecordingError(f"{path}: row {row_number}: part {part_id} labelled twice")
            out[part_id] = row[1].strip()
    return out


def write_report(path, report: dict) -> None:
    Path(path).write_text(json.dumps(report, indent=2) + "\n")

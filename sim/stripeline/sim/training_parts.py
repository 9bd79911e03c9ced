"""Training and evaluation parts from the independent envelope generator (sim.envelope), scanned by the real pipeline.

Each scene is `stripeline.sim.envelope.random_scene(seed, parts=2)` (every shape, sizes 15-60 mm, heights
5-60 mm, tops tilted 0-35 degrees in every direction, belt speed and wobble, camera pose, lens, noise and
speckle drawn per scene), rendered by the envelope's own renderer (which shares no geometry with the
pipeline) and reconstructed and inspected exactly as `stripeline replay` does
(stripeline.edge.parts.inspect.inspect_frames, the recording's calibration, the default recipe and rules).

`stripeline train --synthetic N` finds this module through the entry point "synthetic" of the group
`stripeline.training_parts` (sim/pyproject.toml): CLASSES, SETTINGS and rendered_parts() are what it uses.
Training takes the planar-topped parts (cylinders, boxes, wedges) labelled with their true class; domes
and sphere caps are never trained on: they are what `unknown` is for, and the evaluation checks them.

The scene seeds are disjoint per use (SEED_BASE): training `--seed S` takes scenes S * 10**6 + i; the
held-out evaluation sets (bench/bench_classify.py, tests/classify) take HELD_OUT_SEEDS, never used in a
training run or in any choice.

Rendering and reconstruction are the slow steps (several seconds a scene), so each scene's inspected
parts (record, patch, truth) are cached on disk, keyed on the scene seed and a hash of the pipeline's and
the renderer's source files: a change to either re-renders, and a cached scene gives exactly what a fresh
render gives (everything is fixed by the seed).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from stripeline.edge.calibration import Calibration
from stripeline.edge.learn.dataset import nearest_within
from stripeline.edge.learn.features import part_features
from stripeline.edge.learn.training import LabelledPart
from stripeline.edge.parts.classifier import RulesClassifier
from stripeline.edge.parts.inspect import inspect_frames
from stripeline.edge.parts.recipe import Recipe

from .envelope import random_scene, render_scan
from .envelope.scene import PLANAR, class_borders

CLASSES = tuple(name for name, _, _ in class_borders()[1])  # the default recipe's classes, in its order
PARTS_PER_SCENE = 2
# Scene seeds: training run `--seed S` uses S * TRAINING_STRIDE + i (i = 0, 1, ...).
TRAINING_STRIDE = 10 ** 6
# Held-out sets, picked on 2026-12-16 before any result was seen (the date, and the date written the other
# way round): bench/bench_classify.py and tests/classify score on them; no training run may use them.
HELD_OUT_SEEDS = {"A": 20261216, "B": 16122026, "C": 15212026, "D": 17191216, "E": 16121719, "F": 18281216,
                  "G": 21161216}
# Set C was picked at 15:21 UTC that day, after the model was frozen: the first scenes of A and B (up to
# about 60 and 20) had been looked at on an earlier pipeline state while the envelope's quantile and the
# class feature were chosen; C has been used in no choice at all (until its misses were studied for the
# next model, issue 17's second round). D and E were picked at 17:19 UTC that day, before that model was
# built: D (>= 300 parts) is the figure to quote for it, E the second generator seed; neither is used in any choice.
# F was picked at 18:28 UTC that day, when the model was rebuilt (same command, same seed) on the settled laser
# pipeline after D had scored the build on the earlier pipeline: F (>= 300 parts) is the figure to quote for the
# rebuilt model; D and E are still reported.
# G was picked at 19:50 UTC that day, before issue 16's cheaper features were trained on (format 5): the figure to
# quote for that model (F beside it for comparison); used in no choice.
HELD_OUT_STRIDE = 10 ** 4  # set base b, index i: scene seed b * HELD_OUT_STRIDE + i (far above any training seed)
# A measured region whose footprint is off the true one by more than this share is not a measurement of
# that part (a shiny part's mirror ghost merged into it: +55 to +90 % seen): it teaches nothing about the class.
TRAINING_FOOTPRINT_TOLERANCE = 0.3
CACHE_ENV = "STRIPELINE_SCENE_CACHE"  # folder of the per-scene cache (default ~/.cache/stripeline/envelope-scenes)


@dataclass
class ScenePart:
    """One part the pipeline found in an envelope scene, with the true part it shows (None: no true part near)."""

    record: dict
    patch: np.ndarray
    pitch_mm: tuple[float, float]
    truth: dict | None
    scene_seed: int

    def features(self) -> np.ndarray:
        return part_features(self.record, self.patch, self.pitch_mm)


@functools.lru_cache(maxsize=1)
def pipeline_hash() -> str:
    """Once per process (the code it has imported, not edits made since): SHA-256 (16 hex digits) of the
    source the cached scenes depend on: the edge's laser and parts code, the calibration loader, the default
    recipe, and the envelope generator and renderer (not its comparison code, which makes no part)."""
    digest = hashlib.sha256()
    edge = Path(str(resources.files("stripeline.edge")))
    envelope = Path(str(resources.files("stripeline.sim.envelope")))
    files = [edge / "calibration.py", envelope / "__init__.py", envelope / "scene.py", envelope / "render.py"]
    for folder in (edge / "laser", edge / "parts"):
        files += sorted(p for p in folder.iterdir() if p.suffix in (".py", ".c", ".toml"))
    for path in files:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


# What fixes the training parts besides their number and the seed: `stripeline train` keys its parts
# cache on it and writes it into the model's provenance (with the pipeline's hash: the model learns what
# the station measures, so a changed pipeline is a different training set).
SETTINGS = {"generator": "stripeline.sim.envelope.random_scene", "parts_per_scene": PARTS_PER_SCENE,
            "short": True, "kinds": list(PLANAR), "training_stride": TRAINING_STRIDE,
            "footprint_tolerance": TRAINING_FOOTPRINT_TOLERANCE, "pipeline": pipeline_hash()}


def cache_dir() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "stripeline" / "envelope-scenes") / pipeline_hash()


def scan_scene(seed: int, *, cache: bool = True) -> list[ScenePart]:
    """The parts the pipeline finds in envelope scene `seed` (random_scene(seed, parts=PARTS_PER_SCENE)), cached."""
    path = cache_dir() / f"{int(seed)}.npz"
    if cache and path.is_file():
        try:
            return _load_scene(path)
        except (OSError, ValueError, KeyError):
            pass  # an unreadable cache entry is rebuilt, never trusted
    out = _scan(random_scene(int(seed), parts=PARTS_PER_SCENE, short=True), int(seed))
    if cache:
        _save_scene(path, out)
    return out


def _scan(scene, seed: int, scan=None) -> list[ScenePart]:
    scan = scan if scan is not None else render_scan(scene)
    calibration = Calibration.from_dict(json.loads(json.dumps(scan.calibration)), source="envelope calibration")
    recipe = Recipe.default()
    frames = ((frame, encoder) for frame, (_, encoder) in zip(scan.frames, scan.records))
    inspected = inspect_frames(frames, calibration, recipe, RulesClassifier(recipe)).parts
    truths = scan.truth["parts"]
    centres = np.array([t["centroid_mm"] for t in truths])
    out = []
    for part in inspected:
        nearest = nearest_within(part.record["centroid_mm"], centres)
        out.append(ScenePart(part.record, np.asarray(part.patch, np.float32), tuple(float(p) for p in part.pitch_mm),
                             None if nearest is None else truths[nearest], int(seed)))
    return out


def _save_scene(path: Path, parts: list[ScenePart]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps([{"record": p.record, "pitch_mm": list(p.pitch_mm), "truth": p.truth, "seed": p.scene_seed}
                       for p in parts])
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    with tmp.open("wb") as handle:
        np.savez_compressed(handle, meta=meta, **{f"patch{i}": p.patch for i, p in enumerate(parts)})
    tmp.replace(path)  # whole files only: a parallel run never reads half a scene


def _load_scene(path: Path) -> list[ScenePart]:
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        return [ScenePart(m["record"], data[f"patch{i}"], tuple(m["pitch_mm"]), m["truth"], int(m["seed"]))
                for i, m in enumerate(meta)]


def custom_scene(seed: int, parts: list, *, speed_mm_s: float | None = None):
    """Scene `seed`'s rig, camera and belt (random_scene) with `parts` (EnvelopePart, placed by the caller) instead of its own.

    For shapes the generator does not draw (two parts touching, a hemisphere) and for chosen sizes; the
    scan runs from 4 mm before the first part to past the last one's laser shadow, as random_scene's does.
    """
    import dataclasses
    import math

    scene = random_scene(int(seed), parts=1, short=True)
    tallest = max(p.truth(class_borders()[1])["max_height_mm"] for p in parts)
    start = min(p.bounds()[2] for p in parts) - 4.0
    end = max(p.bounds()[3] for p in parts) + tallest * math.tan(math.radians(scene.sheet_deg)) + 4.0
    changes = dict(parts=list(parts), start_mm=start, end_mm=end)
    if speed_mm_s is not None:
        changes["speed_mm_s"] = float(speed_mm_s)
    return dataclasses.replace(scene, **changes)


def scan_custom(scene, scan=None) -> list[ScenePart]:
    """The parts the pipeline finds in a custom_scene (not cached: the scene is the caller's); `scan`: its
    render_scan, if the caller has it already."""
    return _scan(scene, int(scene.seed), scan)


def training_seed(seed: int, index: int) -> int:
    return int(seed) * TRAINING_STRIDE + int(index)


def held_out_seed(name: str, index: int) -> int:
    return HELD_OUT_SEEDS[name] * HELD_OUT_STRIDE + int(index)


def trainable(part: ScenePart) -> bool:
    """A part with a class to learn: paired with a true planar-topped part (domes and caps are left for
    unknown) whose footprint the pipeline measured within TRAINING_FOOTPRINT_TOLERANCE."""
    if part.truth is None or part.truth["kind"] not in PLANAR:
        return False
    return abs(part.record["footprint_mm2"] / part.truth["footprint_mm2"] - 1) <= TRAINING_FOOTPRINT_TOLERANCE


def rendered_parts(n_parts: int, seed: int, recipe: Recipe, progress: bool = True) -> list[LabelledPart]:
    """`n_parts` labelled planar-topped parts from training scenes seed * TRAINING_STRIDE + 0, 1, ...; fixed by the seed."""
    # About 1.3 planar parts a scene: render the scenes that will surely be needed two at a time first
    # (the result is the same as one by one: each scene is fixed by its own seed).
    fill_cache([training_seed(seed, i) for i in range(int(n_parts / 1.6) + 1)], workers=2)
    from stripeline.edge.progress import Progress

    bar = Progress("train: parts from envelope scenes", total=n_parts, enabled=progress)
    out: list[LabelledPart] = []
    index = 0
    while len(out) < n_parts:
        if index > 4 * n_parts + 20:
            raise RuntimeError(f"only {len(out)} of {n_parts} planar parts were found by the pipeline after "
                               f"{index} scenes: check the recipe's segmentation settings")
        scene_seed = training_seed(seed, index)
        for part in scan_scene(scene_seed):
            if trainable(part) and len(out) < n_parts:
                out.append(LabelledPart(part.features(), part.truth["class"],
                                        f"envelope scene {scene_seed} part {part.record['id']}", part.record["class"]))
        index += 1
        bar.step(f"{index} scenes", n=len(out) - bar.done)
    bar.close()
    return out


def scene_rows(seed: int, classifier) -> list:
    """One evaluation Row per true part of scene `seed` (learn.evaluation), with what `classifier` (a
    learn.classifier.ModelClassifier) and the rules said of the measured part paired with it (nearest centroid)."""
    from stripeline.edge.learn.evaluation import Row

    truths = random_scene(int(seed), parts=PARTS_PER_SCENE, short=True).truth()["parts"]  # no render needed
    measured = scan_scene(seed)
    rows = []
    for truth in truths:
        spec = truth["spec"]
        size = 2 * spec["radius_mm"] if truth["kind"] in ("cylinder", "dome", "cap") else max(spec["width_mm"], spec["length_mm"])
        row = Row(truth["kind"], truth["class"], float(truth["border_mm"]), float(size), float(truth["max_height_mm"]),
                  found=False, source=f"envelope scene {seed} part {truth['id']}", shiny=spec["specular"] > 0)
        centres = [p.record["centroid_mm"] for p in measured]
        nearest = nearest_within(truth["centroid_mm"], centres) if centres else None
        if nearest is not None:
            part = measured[nearest]
            prediction = classifier.predict_part(part.record, part.patch, part.pitch_mm)
            row.found, row.model_class, row.probability = True, prediction.class_name, prediction.probability
            row.rules_class = part.record["class"]
        rows.append(row)
    return rows


def fill_cache(seeds, workers: int = 2) -> None:
    """Render and reconstruct the scenes `seeds` into the cache, `workers` processes at a time."""
    seeds = [int(s) for s in seeds if not (cache_dir() / f"{int(s)}.npz").is_file()]
    if workers <= 1 or len(seeds) <= 1:
        for s in seeds:
            scan_scene(s)
        return
    from multiprocessing import get_context

    # Forked from this process: every worker runs the pipeline code this process imported (and hashed),
    # even while the files change on disk.
    with get_context("fork").Pool(workers, initializer=_worker_start) as pool:
        for done, _ in enumerate(pool.imap_unordered(_scan_count, seeds), 1):
            if done % 10 == 0:
                print(f"cache: {done}/{len(seeds)} scenes", file=sys.stderr, flush=True)


def _worker_start() -> None:
    import cv2

    cv2.setNumThreads(1)  # one core per worker


def _scan_count(seed: int) -> int:
    return len(scan_scene(seed))


if __name__ == "__main__":  # python -m stripeline.sim.training_parts WORKERS SET:COUNT... (SET: train-S, A, B)
    import itertools

    lists = []
    for spec in sys.argv[2:]:
        which, count = spec.split(":")
        lists.append([training_seed(int(which[6:]), i) if which.startswith("train-") else held_out_seed(which, i)
                      for i in range(int(count))])
    # interleaved, so a partial fill holds some of every set
    order = [s for group in itertools.zip_longest(*lists) for s in group if s is not None]
    fill_cache(order, int(sys.argv[1]))

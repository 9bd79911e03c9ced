"""Learned part classifier on held-out envelope parts: a table by shape, size, height and border distance against the rules, ECE, the issue's targets, time per part.

The parts come from the independent envelope generator (stripeline.sim.envelope) on the held-out scene
seeds of stripeline.sim.training_parts.HELD_OUT_SEEDS (set A: 2026-12-16, the date the model card was
written; set B: a second generator seed, reported separately), scanned by the pipeline as replay does.
No training run and no choice of features, model or thresholds used them. Scenes are cached
(~/.cache/stripeline/envelope-scenes, keyed on the pipeline's source), so a rerun only refits the table;
the first run renders (tens of seconds a scene on a loaded 2-core machine).

BENCH_CLASSIFY_SCENES (default 160: about 320 parts) and BENCH_CLASSIFY_SCENES_B (default 30) set the sizes;
BENCH_CLASSIFY_MODEL another model file; BENCH_CLASSIFY_WORKERS the rendering processes (default 2).
"""

import os
import time

import cv2
import numpy as np

from stripeline.edge.learn import DEFAULT_MODEL
from stripeline.edge.learn.classifier import ModelClassifier
from stripeline.edge.learn.evaluation import done_when, format_table
from stripeline.edge.parts.classifier import RulesClassifier
from stripeline.edge.parts.recipe import Recipe
from stripeline.sim.training_parts import fill_cache, held_out_seed, pipeline_hash, scan_scene, scene_rows


def main() -> None:
    cv2.setNumThreads(1)
    model = ModelClassifier(os.environ.get("BENCH_CLASSIFY_MODEL") or DEFAULT_MODEL)
    sizes = {"A": int(os.environ.get("BENCH_CLASSIFY_SCENES", "160")), "B": int(os.environ.get("BENCH_CLASSIFY_SCENES_B", "30"))}
    workers = int(os.environ.get("BENCH_CLASSIFY_WORKERS", "2"))
    print(f"model {model.model_id}; pipeline source {pipeline_hash()}")
    for name, count in sizes.items():
        seeds = [held_out_seed(name, i) for i in range(count)]
        fill_cache(seeds, workers)
        rows = [row for seed in seeds for row in scene_rows(seed, model)]
        print(format_table(rows, f"held-out set {name} (scenes {seeds[0]}..{seeds[-1]})"))
        for check, (met, figures) in done_when(rows).items():
            print(f"  {'MET ' if met else 'NOT MET'} {check}: {figures}")

    # Time per part, one core: features + onnxruntime against the rules (the plain baseline).
    parts = [p for i in range(min(10, sizes["A"])) for p in scan_scene(held_out_seed("A", i))]
    rules = RulesClassifier(Recipe.default())
    for label, classify in (("model (features + onnxruntime)", model.classify), ("rules", rules.classify)):
        times = []
        for part in parts:
            t0 = time.perf_counter()
            classify(part.record, part.patch, part.pitch_mm)
            times.append(time.perf_counter() - t0)
        print(f"time per part, {label}: median {1e3 * np.median(times):.3f} ms over {len(times)} parts")


if __name__ == "__main__":
    main()

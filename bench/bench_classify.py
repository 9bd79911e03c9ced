"""Learned part classifier: time per part (features + onnxruntime) and accuracy against the rules on unseen parts.

Renders BENCH_CLASSIFY_PARTS parts (default 24) of sizes the shipped model was not trained on, with noise
and +-30 % belt wobble, reconstructs them with the laser pipeline and scores the shipped model and the
recipe rules on the same parts; then times classification per part on one core.
"""

import os
import time

import cv2
import numpy as np

from stripeline.edge.learn import DEFAULT_MODEL
from stripeline.edge.learn.classifier import ModelClassifier
from stripeline.edge.learn.features import part_features
from stripeline.edge.parts.classifier import RulesClassifier
from stripeline.edge.parts.recipe import Recipe
from stripeline.sim.laser_render import RenderOptions
from stripeline.sim.laser_scene import BeltMotion
from stripeline.sim.training_parts import CLASSES, UNSEEN_SIZES, lay_out, random_part, scan_parts


def main() -> None:
    cv2.setNumThreads(1)
    n_parts = int(os.environ.get("BENCH_CLASSIFY_PARTS", "24"))
    recipe = Recipe.default()
    rules = RulesClassifier(recipe)
    model = ModelClassifier(DEFAULT_MODEL)
    rng = np.random.default_rng(int(os.environ.get("BENCH_CLASSIFY_SEED", "99")))
    inspected = []
    while len(inspected) < n_parts:
        count = min(6, n_parts - len(inspected))
        parts = lay_out([random_part(rng, CLASSES[(len(inspected) + i) % 3], UNSEEN_SIZES) for i in range(count)], rng)
        motion = BeltMotion(speed_mm_s=float(rng.uniform(30, 45)), wobble=0.3, seed=int(rng.integers(1 << 30)))
        options = RenderOptions(noise_dn=2.0, speckle=0.28, ambient_dn=10.0)
        inspected += [(p, t) for p, t in scan_parts(parts, recipe, rules, motion, options, seed=int(rng.integers(1 << 30)))
                      if t is not None]
    truth = [t["class"] for _, t in inspected]
    said_rules = [p.record["class"] for p, _ in inspected]
    said_model = [model.classify(p.record, p.patch, p.pitch_mm).class_name for p, _ in inspected]
    acc_model = np.mean([a == b for a, b in zip(said_model, truth)])
    acc_rules = np.mean([a == b for a, b in zip(said_rules, truth)])
    print(f"unseen sizes, noise, +-30 % wobble: {len(truth)} parts; model {100 * acc_model:.1f} % right, "
          f"rules {100 * acc_rules:.1f} % right (model unknown on {said_model.count('unknown')})")

    repeats = 50
    timings = {"features": [], "onnx": [], "classify": [], "rules": []}
    for part, _ in inspected:
        t0 = time.perf_counter()
        for _ in range(repeats):
            features = part_features(part.record, part.patch, part.pitch_mm)
        t1 = time.perf_counter()
        for _ in range(repeats):
            model.model.predict(features[None, :])
        t2 = time.perf_counter()
        for _ in range(repeats):
            model.classify(part.record, part.patch, part.pitch_mm)
        t3 = time.perf_counter()
        for _ in range(repeats):
            rules.classify(part.record)
        t4 = time.perf_counter()
        for key, dt in zip(timings, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            timings[key].append(dt / repeats * 1e6)
    shape = inspected[0][0].patch.shape
    print(f"time per part on one core (patches ~{shape[1]}x{shape[0]} cells at {inspected[0][0].pitch_mm[0]:.2f} mm):")
    for key, values in timings.items():
        print(f"  {key:9s} median {np.median(values):8.1f} us   max {np.max(values):8.1f} us")
    print(f"model file {DEFAULT_MODEL.name}: {DEFAULT_MODEL.stat().st_size} bytes, id {model.model_id}")


if __name__ == "__main__":
    main()

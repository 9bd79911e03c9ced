"""Learned part classifier on held-out envelope parts: a table by shape, size, height and border distance against the rules, ECE, the issue's targets, time per part.

The parts come from the independent envelope generator (stripeline.sim.envelope) on the held-out scene
seeds of stripeline.sim.training_parts.HELD_OUT_SEEDS, scanned by the pipeline as replay does: set G
(picked before issue 16's cheaper features were trained on, used in no choice: the figure to quote,
>= 300 parts), set F (picked when the previous model was rebuilt on the settled pipeline: its figure, kept
for comparison), set D (picked before the model's design was frozen; it scored the first build, on the
earlier pipeline) and set E (a second generator seed, reported separately). Sets C, A and B were looked at while the model was
designed (C's misses of the previous model chose the features): BENCH_CLASSIFY_DEV_SCENES > 0 adds them.
No training run used any of them. Scenes are cached (~/.cache/stripeline/envelope-scenes, keyed on the
pipeline's source), so a rerun only refits the table; the first run renders (tens of seconds a scene on a
loaded 2-core machine).

Then shapes the generator does not draw (BENCH_CLASSIFY_CHOSEN scenes each, default 4, rendered every run):
two cylinders touching and hemispheres.

BENCH_CLASSIFY_SCENES_G and BENCH_CLASSIFY_SCENES_F (default 155 each: about 310 parts), BENCH_CLASSIFY_SCENES
(set D, default 155) and BENCH_CLASSIFY_SCENES_E (default 50) set the sizes (0 leaves a set out);
BENCH_CLASSIFY_MODEL another model file; BENCH_CLASSIFY_WORKERS the rendering processes (default 2);
BENCH_CLASSIFY_CHOSEN=0 leaves out the shapes the generator does not draw.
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
from stripeline.sim.envelope import EnvelopePart
from stripeline.sim.training_parts import (custom_scene, fill_cache, held_out_seed, pipeline_hash, scan_custom, scan_scene,
                                           scene_rows)


def main() -> None:
    cv2.setNumThreads(1)
    model = ModelClassifier(os.environ.get("BENCH_CLASSIFY_MODEL") or DEFAULT_MODEL)
    sizes = {"G": int(os.environ.get("BENCH_CLASSIFY_SCENES_G", "155")), "F": int(os.environ.get("BENCH_CLASSIFY_SCENES_F", "155")),
             "D": int(os.environ.get("BENCH_CLASSIFY_SCENES", "155")), "E": int(os.environ.get("BENCH_CLASSIFY_SCENES_E", "50"))}
    dev = int(os.environ.get("BENCH_CLASSIFY_DEV_SCENES", "0"))
    if dev > 0:
        sizes.update({"C": dev, "A": dev, "B": min(dev, 25)})
    workers = int(os.environ.get("BENCH_CLASSIFY_WORKERS", "2"))
    print(f"model {model.model_id}; pipeline source {pipeline_hash()}")
    for name, count in sizes.items():
        if count <= 0:
            continue
        seeds = [held_out_seed(name, i) for i in range(count)]
        fill_cache(seeds, workers)
        rows = [row for seed in seeds for row in scene_rows(seed, model)]
        print(format_table(rows, f"held-out set {name} (scenes {seeds[0]}..{seeds[-1]})"))
        for check, (met, figures) in done_when(rows).items():
            print(f"  {'MET ' if met else 'NOT MET'} {check}: {figures}")

    chosen = int(os.environ.get("BENCH_CLASSIFY_CHOSEN", "4"))
    if chosen > 0:
        touching_and_spheres(model, chosen)

    # Time per part, one core: features + onnxruntime against the rules (the plain baseline), in CPU time of
    # this process (the wall clock on a loaded 2-core machine is mostly other processes' time).
    timed = next((name for name in ("D", "G", "F", "E") if sizes.get(name, 0) > 0), None)
    if timed is None:
        return
    parts = [p for i in range(min(10, sizes[timed])) for p in scan_scene(held_out_seed(timed, i))]
    rules = RulesClassifier(Recipe.default())
    for label, classify in (("model (features + onnxruntime)", model.classify), ("rules", rules.classify)):
        times = []
        for part in parts:
            t0 = time.process_time()
            classify(part.record, part.patch, part.pitch_mm)
            times.append(time.process_time() - t0)
        print(f"time per part, {label}: median {1e3 * np.median(times):.3f} ms of CPU over {len(times)} parts of set {timed} "
              f"(load average {os.getloadavg()[0]:.1f})")


def touching_and_spheres(model, count: int) -> None:
    """Shapes the generator does not draw: two cylinders touching (heights and tilts drawn), and hemispheres
    (a sphere's top as the camera sees it). The right answer for both is unknown."""
    rng = np.random.default_rng(20261216)
    said = {"two touching": [], "hemisphere": []}
    for i in range(count):
        r1, r2 = float(rng.uniform(10, 18)), float(rng.uniform(10, 18))
        h1, h2 = float(rng.uniform(6, 35)), float(rng.uniform(6, 35))
        pair = [EnvelopePart("cylinder", x_mm=-r1, y_mm=20 + max(r1, r2), radius_mm=r1, height_mm=h1,
                             tilt_deg=float(rng.uniform(0, 10)), azimuth_deg=float(rng.uniform(0, 360))),
                EnvelopePart("cylinder", x_mm=r2 - 0.01, y_mm=20 + max(r1, r2), radius_mm=r2, height_mm=h2,
                             tilt_deg=float(rng.uniform(0, 10)), azimuth_deg=float(rng.uniform(0, 360)))]
        found = scan_custom(custom_scene(held_out_seed("B", 900 + i), pair))
        said["two touching"] += [model.predict_part(p.record, p.patch, p.pitch_mm).class_name for p in found]
        r = float(rng.uniform(8, 25))
        found = scan_custom(custom_scene(held_out_seed("B", 950 + i), [EnvelopePart("cap", x_mm=0.0, y_mm=20 + r, radius_mm=r, height_mm=r)]))
        said["hemisphere"] += [model.predict_part(p.record, p.patch, p.pitch_mm).class_name for p in found]
    for label, classes in said.items():
        unknown = sum(c == "unknown" for c in classes)
        print(f"{label} ({count} scenes): {len(classes)} regions found, model unknown on {unknown} "
              f"({', '.join(classes)})")


if __name__ == "__main__":
    main()

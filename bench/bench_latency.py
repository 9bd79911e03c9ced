"""The part end's own cost (issue 16): what the processing thread does when a part is ready, per part, on
one core, with the machine's load and a plain baseline measured in the same run.

For the demo rig (376x240, the live station's) and the paper rig (752x480, the issue's camera): a rendered
scan of four cylinders (flat, 12 and 30 degree tops) goes frame by frame through the daemon's LaserPipeline
and PartWindows (as the processing thread feeds them); each ready window is then cut again and again, timed
in CPU seconds of this process, split into the height map, the gap fill and the inspection (segment, measure,
rules), and the learned classifier's features and ONNX run on each part; beside it the previous cut's
height map (the belt's whole width) in the same run. Budget: the whole latency (tail
leaves the laser -> part on Zenoh) p95 <= 50 ms at 45 mm/s, of which this is the daemon's work; features
<= 2 ms a part. Prints, never asserts.
"""

from __future__ import annotations

import copy
import math
import os
import sys
import time

# as the `stripeline` command does before numpy loads (proto/cli.py): one BLAS thread (its workers spinning on
# the second core doubled the cut's CPU)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from stripeline.edge.calibration import Calibration
from stripeline.edge.daemon.pipeline import CUT_ABOVE_MM, CUT_MARGIN_MM, LaserPipeline, fill_frame_gaps
from stripeline.edge.daemon.windows import PartWindows
from stripeline.edge.laser.cli import numpy_cog
from stripeline.edge.learn import DEFAULT_MODEL
from stripeline.edge.learn.classifier import ModelClassifier
from stripeline.edge.learn.features import part_features
from stripeline.edge.parts.inspect import inspect_heightmap, segment_seen
from stripeline.edge.parts.measure import measure
from stripeline.proto.errors import StripelineError
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, scan_frames

LATENCY_BUDGET_MS = 50.0      # p95, tail leaves the laser -> part on Zenoh (issue 16)
FEATURES_BUDGET_MS = 2.0      # classifier features a part (issue 16)
SPEED_MM_S = 45.0
DEMO_CPM = 500 / (math.pi * 30.0)   # the demo plant's counts per mm


def cpu_ms(fn, repeats: int) -> float:
    """Least CPU time of `repeats` calls (ms): what one core does when it is ours on a loaded machine."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best * 1e3


def baseline(seconds: float = 1.0) -> tuple[float, float]:
    """(plain numpy CoG profiles per CPU s at 752x480, pure-Python loop steps per CPU s): the machine's pace."""
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 60, (480, 752), dtype=np.uint8)
    done, t0 = 0, time.process_time()
    while time.process_time() - t0 < seconds:
        numpy_cog(frame)
        done += 1
    cog = done / (time.process_time() - t0)
    t0, steps = time.process_time(), 0
    while time.process_time() - t0 < seconds / 2:
        for _ in range(100_000):
            steps += 1
    return cog, steps / (time.process_time() - t0)


def rig(name: str, calib: dict, model: ModelClassifier | None, repeats: int) -> None:
    parts = [PartSpec("cylinder", x_mm=-4.0 + 3 * i, y_mm=40.0 + 70 * i, radius_mm=18.0, height_mm=22.0,
                      slope_deg=[0.0, 12.0, 30.0][i % 3], slope_dir_deg=40.0) for i in range(4)]
    frames = [(enc, frame) for _, enc, frame, _ in
              scan_frames(calib, parts, BeltMotion(speed_mm_s=SPEED_MM_S, wobble=0.0), fps=40.0, start_count=10_000)]
    pipeline = LaserPipeline(Calibration.from_dict(calib))
    windows = PartWindows(pipeline, virtual=True, gate_to_laser=600, padding=pipeline.min_padding_counts)
    ready = []
    t0 = time.process_time()
    for encoder, image in frames:
        ready += windows.advance(encoder, pipeline.add_frame(image, encoder))
    per_frame = (time.process_time() - t0) / len(frames) * 1e3
    b = pipeline.builder
    recipe, classifier = pipeline.current()
    split = {"columns": 0.0, "height map of them": 0.0, "gap fill": 0.0, "inspect (segment, measure, rules)": 0.0}
    cut, whole, features, onnx, cells = [], [], [], [], []
    for w in ready:
        y0, y1 = sorted((b.y_of_encoder(w.start), b.y_of_encoder(w.end)))
        cut.append(cpu_ms(lambda: pipeline.cut(w.start, w.end), repeats))
        # the previous cut's map (the belt's whole width), timed in the same run: the plain baseline
        whole.append(cpu_ms(lambda: b.heightmap(y0, y1), repeats))
        cols = b.part_columns(y0, y1, above_mm=CUT_ABOVE_MM, margin_mm=CUT_MARGIN_MM)
        split["columns"] += cpu_ms(lambda: b.part_columns(y0, y1, above_mm=CUT_ABOVE_MM, margin_mm=CUT_MARGIN_MM), repeats)
        split["height map of them"] += cpu_ms(lambda: b.heightmap(y0, y1, columns=cols), repeats)
        hm = b.heightmap(y0, y1, columns=cols)
        copies = [copy.deepcopy(hm) for _ in range(repeats)]
        split["gap fill"] += cpu_ms(lambda: fill_frame_gaps(copies.pop(), *b.profile_spans()), repeats)
        fill_frame_gaps(hm, *b.profile_spans())
        split["inspect (segment, measure, rules)"] += cpu_ms(
            lambda: inspect_heightmap(hm, recipe, classifier, profiles=b.profile_spans()), repeats)
        for region in segment_seen(hm, recipe.segmentation):
            m, patch = measure(hm, region), region.patch(hm).copy()
            features.append(cpu_ms(lambda: part_features(m, patch, hm.pitch), repeats))
            if model is not None:
                onnx.append(cpu_ms(lambda: model.classify(m, patch, hm.pitch), repeats))
            cells.append(int(region.mask.sum()))
    n = max(len(ready), 1)
    shape = calib["image_size"]
    end = float(np.median(cut))
    print(f"part end, {name} rig ({shape[0]}x{shape[1]}, {len(ready)} parts, map {hm.z.shape[1]} columns): cut "
          f"median {end:.1f} ms, max {max(cut):.1f} ms of CPU a part = {end * SPEED_MM_S / 1e3:.2f} mm of belt at "
          f"{SPEED_MM_S:.0f} mm/s [the whole latency's budget p95 {LATENCY_BUDGET_MS:.0f} ms: the cut alone "
          f"{'fits' if max(cut) <= LATENCY_BUDGET_MS else 'MISSES it'}]; of it "
          + ", ".join(f"{k} {v / n:.1f} ms" for k, v in split.items())
          + f"; the whole width's map (the previous cut's, same run) {np.median(whole):.1f} ms; the frames before it "
          f"{per_frame:.2f} ms each")
    feat = float(np.median(features)) if features else float("nan")
    print(f"part end, {name} rig: classifier features median {feat:.2f} ms a part (footprints of "
          f"{int(np.median(cells)) if cells else 0} cells) [budget {FEATURES_BUDGET_MS:.0f} ms: "
          f"{'met' if feat <= FEATURES_BUDGET_MS else f'MISSED by {feat / FEATURES_BUDGET_MS:.1f}x'}]; "
          f"features + ONNX {np.median(onnx) if onnx else float('nan'):.2f} ms")


def main() -> int:
    cv2.setNumThreads(1)
    quick = "--quick" in sys.argv
    cog, steps = baseline(0.5 if quick else 1.5)
    print(f"part end: machine load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; baseline in this run: "
          f"plain numpy CoG {cog:,.0f} profiles/s at 752x480 per CPU s (the issue's slow board: 604-880), "
          f"{steps / 1e6:.1f} M pure-Python loop steps/s; times below are the least CPU time of "
          f"{2 if quick else 5} runs")
    try:
        model = ModelClassifier(DEFAULT_MODEL)
    except StripelineError as e:      # ModelError: a model file out of step with the features' contract
        print(f"part end: the shipped model does not load ({e}); features timed without ONNX")
        model = None
    repeats = 2 if quick else 5
    rig("demo", paper_calibration(image_size=(376, 240), mm_per_px=0.42, mm_per_count=1.0 / DEMO_CPM), model, repeats)
    rig("paper", paper_calibration(), model, repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())

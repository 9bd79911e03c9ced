"""Issue 10's envelope figures: random scenes from the independent oracle through the pipeline, errors against the targets.

Prints, does not assert. Run: .venv/bin/python bench/bench_envelope.py [--scenes N] [--replay] [--short]
Scenes are seeds 1000.. of stripeline.sim.envelope.random_scene over the whole envelope (the tests use seeds
0-29 with short scans); each runs through the functions `stripeline replay` calls with the frames in memory,
or, with --replay, through write_recording and replay itself (PNG writing and reading included).
"""

import argparse
import math
import sys
import tempfile
import time

import numpy as np

from stripeline.sim.envelope import random_scene, render_scan
from stripeline.sim.envelope.compare import (CLASS_MARGIN_MM, PAIR_WITHIN_MM, RELATIVE, TARGETS, cells_above_truth,
                                             compare_parts, part_failures, replay_recording, run_pipeline)

FIRST_SEED = 1000


def out_of_target(row: dict) -> list[tuple[str, float, float]]:
    """(target, error, limit) of each target a compared part misses (the same rules as compare.part_failures)."""
    out = []
    for key, tol in TARGETS.items():
        if key == "top_range_mm" and not row["truth"]["planar_top"]:
            continue
        if abs(row["errors"][key]) > tol:
            out.append((key, row["errors"][key], tol))
    if row["class_checked"] and not row["class_ok"]:
        out.append((f"class {row['measured']['class']} for {row['truth']['class']}", row["errors"]["top_range_mm"],
                    row["truth"]["border_mm"]))
    return out


def shown(key: str, error: float, limit: float) -> str:
    if key == "not found":
        return f"not found within {limit:g} mm"
    if key.startswith("class"):
        return f"{key} (top range error {error:+.3f} mm, {limit:.2f} mm from a border)"
    if key in RELATIVE:
        return f"{key} {error * 100:+.2f} % (limit {limit * 100:g} %)"
    return f"{key} {error:+.3f} mm (limit {limit:g} mm)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--replay", action="store_true", help="write each recording and run replay on it")
    parser.add_argument("--short", action="store_true", help="the tests' short scans (frames >= 0.25 mm of belt apart)")
    args = parser.parse_args()
    if not 1 <= args.scenes <= 10000:
        parser.error("--scenes must be 1..10000")

    errors = {k: [] for k in TARGETS}
    planar_top_range = []
    class_checked = class_right = missed = extra = 0
    failing_parts = parts_total = 0
    failures = []  # (seed, part id, kind, [(target, error, limit)]) of each part outside a target
    cells_bad_scenes = 0
    worst = {k: (0.0, None) for k in TARGETS}
    render_s = pipeline_s = 0.0
    frames_total = 0
    start = time.monotonic()
    for n, seed in enumerate(range(FIRST_SEED, FIRST_SEED + args.scenes), start=1):
        t0 = time.process_time()
        scan = render_scan(random_scene(seed, short=args.short))
        t1 = time.process_time()
        if args.replay:
            with tempfile.TemporaryDirectory() as tmp:
                result = replay_recording(scan, tmp)
        else:
            result = run_pipeline(scan)
        t2 = time.process_time()
        render_s += t1 - t0
        pipeline_s += t2 - t1
        frames_total += len(scan.frames)
        rows = compare_parts(scan.truth, result)
        extra += max(0, len(result.parts) - sum(r["measured"] is not None for r in rows))
        for row in rows:
            parts_total += 1
            if row["measured"] is None:
                missed += 1
                failing_parts += 1
                failures.append((seed, row["id"], row["kind"], [("not found", math.nan, PAIR_WITHIN_MM)]))
                continue
            if part_failures(row):
                failing_parts += 1
                failures.append((seed, row["id"], row["kind"], out_of_target(row)))
            for key in TARGETS:
                e = row["errors"][key]
                if key == "top_range_mm" and not row["truth"]["planar_top"]:
                    continue
                errors[key].append(e)
                if abs(e) > abs(worst[key][0]):
                    worst[key] = (e, f"seed {seed} part {row['id']} {row['kind']}")
            if row["class_checked"]:
                class_checked += 1
                class_right += bool(row["class_ok"])
        cells = cells_above_truth(scan, result)
        cells_bad_scenes += cells["above"] > 0
        scan.frames = []
        elapsed = time.monotonic() - start
        print(f"\rbench envelope: {n}/{args.scenes} scenes, {frames_total} frames, {elapsed:.0f} s", end="",
              file=sys.stderr, flush=True)
    print(file=sys.stderr)

    path = "write_recording + stripeline replay" if args.replay else "inspect_frames in memory (what replay calls)"
    print(f"envelope: {args.scenes} random scenes (seeds {FIRST_SEED}..{FIRST_SEED + args.scenes - 1}, "
          f"{'short' if args.short else 'whole envelope'}), {parts_total} parts, {frames_total} frames; pipeline: {path}")
    print(f"{'measurement':<16} {'worst':>10} {'95th pct':>10} {'median':>10} {'target':>8}   worst at")
    for key, tol in TARGETS.items():
        e = np.abs(np.array(errors[key])) if errors[key] else np.zeros(1)
        scale, unit = (100.0, "%") if key in RELATIVE else (1.0, "mm")
        w, where = worst[key]
        print(f"{key:<16} {w * scale:>+8.3f}{unit:<2} {np.percentile(e, 95) * scale:>8.3f}{unit:<2} "
              f"{np.median(e) * scale:>8.3f}{unit:<2} {tol * scale:>6g}{unit:<2}   {where}")
    print("(top_range_mm over planar tops only; curved tops are drawn >= 1.5 mm from a class border)")
    accuracy = class_right / class_checked * 100 if class_checked else 0.0
    print(f"class accuracy: {accuracy:.1f} % of {class_checked} parts at least {CLASS_MARGIN_MM} mm from a border")
    print(f"parts within every target: {parts_total - failing_parts}/{parts_total}; not found: {missed}; extra parts: {extra}")
    if failures:
        print(f"parts outside a target ({len(failures)}): seed, part, kind: target error (limit) ...")
        for seed, pid, kind, what in failures:
            print(f"  seed {seed} part {pid} {kind:<8} " + "; ".join(shown(*w) for w in what))
    print(f"scenes with a map cell > 1 mm above the true surface (outside the step band): {cells_bad_scenes}/{args.scenes}")
    print(f"cpu: render {render_s / max(frames_total, 1) * 1000:.1f} ms/frame, pipeline "
          f"{pipeline_s / max(frames_total, 1) * 1000:.1f} ms/frame (the pipeline's own bench: stripeline bench laser)")


if __name__ == "__main__":
    main()

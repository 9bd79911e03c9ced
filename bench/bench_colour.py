"""Colour head figures: time per part on one core at the demo size, agreement with the truth and with the laser head.

Prints, does not assert. Run: .venv/bin/python bench/bench_colour.py [--quick]
The same seeded random parts (boxes, cylinders with tilted tops, domes, steps; random colours and darkness) are
rendered for both heads: the colour head by stripeline.sim.colour_head (640x480 camera, 1024x768 projector), the
laser head by stripeline.sim.laser_scene (paper-001 rig) and its pipeline (inspect_frames).
"""

import os
import sys
import time

# One core, as the target says: OpenBLAS (numpy's matrix products, e.g. the measurement's plane fits) otherwise
# runs on every core and its threads spin after each call, which counted ~50 ms a part of CPU on two cores.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2
import numpy as np

from stripeline.edge.calibration import Calibration
from stripeline.edge.colour.head import ColourHead
from stripeline.edge.colour.rig import ColourRig
from stripeline.edge.laser.scan import ScanBuilder
from stripeline.edge.oneshot.procam import from_fields
from stripeline.edge.oneshot.single import SingleReconstructor, decode_edges, find_edges, normalise
from stripeline.edge.oneshot.transitions import transition_pattern
from stripeline.edge.parts.classifier import RulesClassifier
from stripeline.edge.parts.inspect import inspect_frames
from stripeline.edge.parts.recipe import Recipe
from stripeline.sim.colour_head import (HeadRig, part_scene, random_albedo, random_part, render_shot,
                                        truth_measurements, truth_section)
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_scene import START_COUNT, BeltMotion, paper_calibration, scan_frames

cv2.setNumThreads(1)  # one core, as the target says
MM_PER_COUNT = 0.05
KINDS = ("box", "cylinder", "dome", "step")


def make_parts(count: int, seed: int = 14):
    rng = np.random.default_rng(seed)
    parts, y = [], START_COUNT * MM_PER_COUNT + 40.0
    for i in range(count):
        group = random_part(rng, y, KINDS[i % len(KINDS)])
        parts.append((KINDS[i % len(KINDS)], group, random_albedo(rng)))
        y += 75.0
    return parts


def cpu_ms(fn, repeats):
    out, times = None, []
    for _ in range(repeats):
        t0 = time.process_time()
        out = fn()
        times.append(1000 * (time.process_time() - t0))
    return out, float(np.median(times))


def main(quick: bool) -> None:
    count = 4 if quick else 12
    repeats = 3 if quick else 5
    rig = HeadRig()
    pattern = transition_pattern()
    calibration = paper_calibration(mm_per_count=MM_PER_COUNT)
    builder = ScanBuilder(Calibration.from_dict(calibration))  # the laser map's grid
    colour_rig = ColourRig.from_dict(truth_section(rig, MM_PER_COUNT), MM_PER_COUNT)
    head = ColourHead(colour_rig, pattern, pitch_mm=builder.pitch, x_range=(builder.grid_x[0], builder.grid_x[-1]))
    parts = make_parts(count)
    print(f"colour head: camera {rig.cam_size[0]}x{rig.cam_size[1]}, projector {rig.proj_size[0]}x{rig.proj_size[1]}, "
          f"{len(pattern)} transition-coded edges; {rig.cam_height_mm:.0f} mm above the belt, baseline "
          f"{rig.baseline_mm:.0f} mm; laser map pitch {builder.pitch:.3f} mm; one core (cv2 threads 1)")
    t0 = time.perf_counter()
    shots = []
    for i, (kind, group, albedo) in enumerate(parts):
        scene = part_scene(rig, group, mm_per_count=MM_PER_COUNT, seed=i, part_albedo=[albedo] * len(group))
        shots.append((scene, render_shot(rig, scene, pattern.to_image(), supersample=2).image))
    print(f"rendered {count} shots (supersampled 2x2) in {time.perf_counter() - t0:.1f} s")

    # ---- speed ----
    procam = from_fields(rig.procam(), "truth")
    generic = SingleReconstructor(procam, pattern)
    per_part, decode_only, generic_ms, stages = [], [], [], []
    results = []
    for scene, image in shots:
        res, ms = cpu_ms(lambda: head.process(image, scene.fire_count), repeats)
        per_part.append(ms)
        stages.append(res.times_s)
        results.append(res)
        _, d = cpu_ms(lambda: decode_edges(find_edges(*normalise(image), local=True), pattern, image.shape[:2]), repeats)
        decode_only.append(d)
        _, g = cpu_ms(lambda: generic.run(image), 1 if quick else 2)
        generic_ms.append(g)
    st = {k: 1000 * float(np.median([s.get(k, 0.0) for s in stages])) for k in ("decode", "triangulate", "raster", "measure")}
    print(f"time per part (CPU, median of {repeats}): median {np.median(per_part):.1f} ms, worst {max(per_part):.1f} ms "
          f"(target <= 100 ms)")
    print(f"  stages (wall, median): decode {st['decode']:.1f}, triangulate {st['triangulate']:.1f}, "
          f"raster {st['raster']:.1f}, segment+measure {st['measure']:.1f} ms")
    print(f"  baselines: decoding alone over the whole image {np.median(decode_only):.1f} ms; issue 15's generic "
          f"one-camera path (decode + triangulate, no raster/measure) {np.median(generic_ms):.1f} ms")

    # ---- the laser head on the same parts ----
    t0 = time.perf_counter()
    offset = START_COUNT * MM_PER_COUNT
    laser_parts = [PartSpec(**{**p.__dict__, "y_mm": p.y_mm - offset}) for _, group, _ in parts for p in group]
    frames = ((frame, encoder) for _, encoder, frame, _ in
              scan_frames(calibration, laser_parts, BeltMotion(speed_mm_s=20.0, wobble=0.3, seed=11), seed=5))
    recipe = Recipe.default()
    scan = inspect_frames(frames, Calibration.from_dict(calibration), recipe, RulesClassifier(recipe))
    print(f"laser head: {len(scan.builder.encoders)} frames rendered and reconstructed in {time.perf_counter() - t0:.1f} s, "
          f"{len(scan.parts)} parts")

    # ---- agreement ----
    print(f"{'part':9s} {'colour - truth':>28s}   {'laser - truth':>28s}   {'colour - laser':>22s}  hit")
    print(f"{'':9s} {'max mm':>9s} {'vol %':>8s} {'fp %':>8s}   {'max mm':>9s} {'vol %':>8s} {'fp %':>8s}   "
          f"{'max mm':>9s} {'vol %':>8s}")
    rows = []
    for (kind, group, _), res in zip(parts, results):
        truth = truth_measurements(group)
        cy = 0.5 * (min(p.bounds()[2] for p in group) + max(p.bounds()[3] for p in group))
        laser = min(scan.parts, key=lambda q: abs(q.record["centroid_mm"][1] - cy)).record if scan.parts else None
        if not res.ok:
            print(f"{kind:9s} colour head: {res.message}")
            continue
        m = res.measurements
        c = (m["max_height_mm"] - truth["max_height_mm"], 100 * (m["volume_mm3"] / truth["volume_mm3"] - 1),
             100 * (m["footprint_mm2"] / truth["footprint_mm2"] - 1))
        if laser is not None and abs(laser["centroid_mm"][1] - cy) < 10:
            lz = (laser["max_height_mm"] - truth["max_height_mm"], 100 * (laser["volume_mm3"] / truth["volume_mm3"] - 1),
                  100 * (laser["footprint_mm2"] / truth["footprint_mm2"] - 1))
            cl = (m["max_height_mm"] - laser["max_height_mm"], 100 * (m["volume_mm3"] / laser["volume_mm3"] - 1))
        else:
            lz, cl = (np.nan,) * 3, (np.nan,) * 2
        rows.append((kind, c, lz, cl, res.hit_rate))
        print(f"{kind:9s} {c[0]:+9.3f} {c[1]:+8.2f} {c[2]:+8.2f}   {lz[0]:+9.3f} {lz[1]:+8.2f} {lz[2]:+8.2f}   "
              f"{cl[0]:+9.3f} {cl[1]:+8.2f}  {res.hit_rate:.2f}")
    if rows:
        c = np.array([r[1] for r in rows])
        cl = np.array([r[3] for r in rows])
        print(f"colour vs truth: max height worst {np.nanmax(np.abs(c[:, 0])):.3f} mm (target 0.3), volume worst "
              f"{np.nanmax(np.abs(c[:, 1])):.2f} %, mean {np.nanmean(c[:, 1]):+.2f} % (target 3 %)")
        print(f"colour vs laser: max height worst {np.nanmax(np.abs(cl[:, 0])):.3f} mm (target 0.3), volume worst "
              f"{np.nanmax(np.abs(cl[:, 1])):.2f} % (target 3 %); within both targets: "
              f"{int(np.sum((np.abs(cl[:, 0]) <= 0.3) & (np.abs(cl[:, 1]) <= 3)))} of {len(rows)} parts")
        print(f"hit rate: median {np.median([r[4] for r in rows]):.2f}, lowest {min(r[4] for r in rows):.2f}")


if __name__ == "__main__":
    main("--quick" in sys.argv)

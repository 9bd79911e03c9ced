"""Laser pipeline figures: peak-extraction speed (one core) and sub-pixel error, step sharpness, scan accuracy.

Prints, does not assert. Run: .venv/bin/python bench/bench_laser.py [--quick]
"""

import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "laser"))
from laser_stripes import stripe_frame  # noqa: E402

from stripeline.edge.calibration import Calibration  # noqa: E402
from stripeline.edge.laser.cli import time_extraction  # noqa: E402
from stripeline.edge.laser.peaks import PeakExtractor  # noqa: E402
from stripeline.edge.parts.classifier import RulesClassifier  # noqa: E402
from stripeline.edge.parts.inspect import inspect_frames  # noqa: E402
from stripeline.edge.parts.recipe import Recipe  # noqa: E402
from stripeline.sim.laser_parts import height_field  # noqa: E402
from stripeline.sim.laser_scene import START_COUNT, BeltMotion, paper_calibration, paper_parts, scan_frames  # noqa: E402


def numpy_cog(frame: np.ndarray) -> np.ndarray:
    """The plain whole-column centre of gravity the issue quotes for scale."""
    f = frame.astype(np.float32)
    f -= np.float32(20)
    np.maximum(f, 0, out=f)
    rows = np.arange(frame.shape[0], dtype=np.float32)[:, None]
    return (f * rows).sum(axis=0) / f.sum(axis=0)


def speed_and_error(height: int, width: int, seconds: float) -> None:
    frames, truths = zip(*(stripe_frame(height, width, seed=s) for s in range(32)))
    frames = np.stack(frames)
    extractor = PeakExtractor((height, width))
    errors = np.concatenate([extractor(f)[0] - t for f, t in zip(frames, truths)])
    result = time_extraction(frames, seconds)
    cv2.setNumThreads(1)
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds / 2:
        numpy_cog(frames[done % len(frames)])
        done += 1
    cog_rate = done / (time.perf_counter() - start)
    numpy_path = time_extraction_numpy(frames, seconds / 2)
    print(f"peaks {width}x{height} ({result['backend']}; load average {os.getloadavg()[0]:.1f}): "
          f"{result['profiles_per_s']:,.0f} profiles/s on one core "
          f"(per CPU second {result['cpu_profiles_per_s']:,.0f}, best pass {result['best_profiles_per_s']:,.0f}); "
          f"numpy path {numpy_path:,.0f}/s; plain numpy CoG {cog_rate:,.0f}/s, so {result['profiles_per_s'] / cog_rate:.1f}x "
          f"the CoG at the same load (the issue's CoG: 2,800-3,400/s); sub-pixel error on clean stripes: "
          f"RMS {np.sqrt(np.mean(errors ** 2)):.4f} px, max {np.abs(errors).max():.4f} px")


def time_extraction_numpy(frames: np.ndarray, seconds: float) -> float:
    extractor = PeakExtractor(frames.shape[1:], frames.dtype, backend="numpy")
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for i in range(0, len(frames), 8):
            extractor.batch(frames[i:i + 8])
        done += len(frames)
    return done / (time.perf_counter() - start)


def scan_accuracy() -> None:
    calibration = paper_calibration()
    calib = Calibration.from_dict(calibration)
    parts = paper_parts()
    start = time.perf_counter()
    frames = ((frame, encoder) for _, encoder, frame, _ in
              scan_frames(calibration, parts, BeltMotion(speed_mm_s=20.0, wobble=0.3, seed=11), seed=5))
    scan = inspect_frames(frames, calib, Recipe.default(), RulesClassifier(Recipe.default()))
    hm, inspected, n = scan.heightmap, scan.parts, len(scan.builder.encoders)
    print(f"scan: paper-001 rig, belt 20 mm/s +-30 %, {n} frames rendered and reconstructed in {time.perf_counter() - start:.1f} s")
    truths = sorted((p.truth() for p in parts), key=lambda t: t["centroid_mm"][1])
    for part, truth in zip(inspected, truths):
        r = part.record
        print(f"  {truth['spec']['kind']:8s} true {truth['class']:11s} -> {r['class']:11s} {r['decision']}: "
              f"max height {r['max_height_mm'] - truth['max_height_mm']:+.3f} mm, "
              f"volume {100 * (r['volume_mm3'] / truth['volume_mm3'] - 1):+.2f} %, "
              f"footprint {100 * (r['footprint_mm2'] / truth['footprint_mm2'] - 1):+.2f} %, "
              f"slope {r['slope_deg'] - truth['slope_deg']:+.2f} deg")
    offset = START_COUNT * calib.mm_per_count
    truth_map = height_field(parts, hm.xs[None, :], hm.ys[:, None] - offset)
    wrong = np.isfinite(hm.z) & (np.abs(hm.z - truth_map) > 0.5)
    # steps along the profile (x) on sides running along y (where the outline turns along x, the frame
    # spacing sets the error instead): how many of the two cells beside each step are wrong
    d = np.abs(np.diff(truth_map, axis=0)) > 0.5
    near_y = np.zeros_like(wrong)
    near_y[1:] |= d
    near_y[:-1] |= d
    step = (np.abs(np.diff(truth_map, axis=1)) > 0.5) & ~near_y[:, 1:] & ~near_y[:, :-1]
    beside = wrong[:, 1:].astype(int) + wrong[:, :-1].astype(int)
    counts = beside[step]
    band = np.zeros_like(wrong)
    jump = np.abs(np.diff(truth_map, axis=1)) > 0.5
    band[:, 1:] |= jump
    band[:, :-1] |= jump
    band |= near_y
    stray = int((wrong & ~band).sum())
    print(f"  steps across the profile on sides: {len(counts)}; wrong cells beside a step: none {np.mean(counts == 0) * 100:.1f} %, "
          f"one {np.mean(counts == 1) * 100:.1f} %, both {np.mean(counts == 2) * 100:.1f} %; wrong cells away from "
          f"any step: {stray} of {(truth_map > 0).sum()} part cells")


PEAK_BUDGETS = {(480, 752): 8.0, (1088, 2048): 20.0}   # issue 16: times the plain numpy CoG, same run


def roi_speed(height: int, width: int, seconds: float, n_frames: int = 160) -> None:
    """ROI peaks (laser/roi.py) against the full search and the plain numpy CoG on a rendered scan (the band
    needs a stripe that moves as on a belt, not random stripes), batches of 8, CPU time of this process,
    interleaved rounds so the machine's load falls on all three alike."""
    from stripeline.edge.laser.roi import RoiPeaks

    calib = paper_calibration(image_size=(width, height), mm_per_px=0.21 * 752 / width)
    frames = []
    for _, _, frame, _ in scan_frames(calib, paper_parts(extras=False), BeltMotion(speed_mm_s=40.0, wobble=0.3), seed=2):
        frames.append(frame)
        if len(frames) == n_frames:
            break
    frames = np.stack(frames)
    cv2.setNumThreads(1)
    full = PeakExtractor(frames.shape[1:], frames.dtype)
    roi = RoiPeaks(frames.shape[1:], frames.dtype)
    ways = {"cog": lambda fs: [numpy_cog(f) for f in fs], "full": full.batch, "roi": roi.batch}
    cpu = dict.fromkeys(ways, 0.0)
    done = dict.fromkeys(ways, 0)
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for name, run in ways.items():
            t0 = time.process_time()
            for i in range(0, len(frames), 8):
                run(frames[i:i + 8])
            cpu[name] += time.process_time() - t0
            done[name] += len(frames)
    rate = {k: done[k] / max(cpu[k], 1e-9) for k in ways}
    budget = PEAK_BUDGETS.get((height, width))
    ratio = rate["roi"] / rate["cog"]
    verdict = "" if budget is None else f" [budget {budget:.0f}x: {'met' if ratio >= budget else f'MISSED by {budget / ratio:.2f}x'}]"
    s = roi.stats
    print(f"peaks ROI {width}x{height} ({full.backend}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores): "
          f"per CPU second plain numpy CoG {rate['cog']:,.0f} profiles/s (baseline), full search {rate['full']:,.0f} "
          f"({rate['full'] / rate['cog']:.1f}x), ROI {rate['roi']:,.0f} ({ratio:.1f}x){verdict}; the windows read "
          f"{s.rows_per_frame:.0f} of {height} rows a column on average, whole-frame searches {100 * s.full / max(s.frames, 1):.1f} % "
          f"of frames (periodic {s.refresh}, too many columns lost {s.lost}), {s.columns / max(s.frames, 1):.1f} columns a frame "
          f"searched again in full")


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    speed_and_error(480, 752, 1.0 if quick else 3.0)
    speed_and_error(1088, 2048, 1.0 if quick else 3.0)
    roi_speed(480, 752, 2.0 if quick else 6.0)
    roi_speed(1088, 2048, 2.0 if quick else 6.0, n_frames=64 if quick else 96)
    if not quick:
        scan_accuracy()

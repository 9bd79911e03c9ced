"""Commands `stripeline replay` (a recording to measured parts) and `stripeline bench laser` (extraction speed)."""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from stripeline.proto.argtypes import finite_float, int_range
from stripeline.proto.cliconv import add_json, renamed

from ..errors import RecordingError, StripelineError
from ..recording import Recording


def bench_subparsers(subparsers):
    """The `bench` command's own subparsers, created by whichever area registers first (shared by areas)."""
    bench = subparsers.choices.get("bench")
    if bench is None:
        bench = subparsers.add_parser("bench", help="benchmarks of one area (figures, not assertions)")
        bench.set_defaults(func=lambda args: bench.print_help() or 2)
        bench.stripeline_subcommands = bench.add_subparsers(dest="bench_area", metavar="AREA")
    if not hasattr(bench, "stripeline_subcommands"):
        # made by another area in its own way: use its subparsers if it has them
        found = [a for a in bench._actions if isinstance(a, argparse._SubParsersAction)]
        bench.stripeline_subcommands = found[0] if found else bench.add_subparsers(dest="bench_area", metavar="AREA")
    return bench.stripeline_subcommands


def register(subparsers) -> None:
    rp = subparsers.add_parser("replay", help="reconstruct a laser scan recording: parts, height map, cloud, STL",
                               description="Reconstruct a scan recording (docs/recording.md) and write scan.json, "
                                           "heightmap.tiff/.json, heightmap.png (a picture with the parts drawn), cloud.ply and "
                                           "part-<id>.stl to --out.")
    rp.add_argument("recording", type=Path, help="recording folder (frames/, frames.csv, calibration.json)")
    rp.add_argument("--out", "-o", type=Path, required=True, help="output folder (created)")
    rp.add_argument("--recipe", type=Path, default=None, help="recipe TOML (default: the packaged paper-001 recipe)")
    rp.add_argument("--calib", type=Path, default=None, help="calibration.json to use instead of the recording's own")
    rp.add_argument("--quiet", action="store_true", help="no progress on stderr")
    add_json(rp, "the summary (frames, parts, passed, classes, out)")
    rp.set_defaults(func=_replay)

    bl = bench_subparsers(subparsers).add_parser("laser", help="peak-extraction speed on frames already in memory")
    bl.add_argument("--frames", type=Path, required=True, help="a recording folder, or a folder of PNG frames")
    bl.add_argument("--json", action="store_true", help="print {\"profiles_per_s\", \"frame_shape\", ...} as JSON")
    renamed(bl, "--duration", "--seconds", dest="seconds", type=finite_float(0, 3600, "s", lo_open=True), default=2.0,
            help="how long to time (default 2 s)")
    bl.add_argument("--max-frames", type=int_range(1, 100_000), default=64, help="frames loaded into memory (default 64)")
    bl.set_defaults(func=_bench)


def _replay(args) -> int:
    from ..replay import replay

    scan = replay(args.recording, args.out, args.recipe, progress=not args.quiet, calibration_path=args.calib)
    passed = sum(1 for p in scan["parts"] if p["decision"] == "pass")
    if args.json:
        classes = {}
        for p in scan["parts"]:
            classes[p["class"]] = classes.get(p["class"], 0) + 1
        print(json.dumps({"out": str(args.out), "frames": scan["frames"], "parts": len(scan["parts"]),
                          "passed": passed, "failed": len(scan["parts"]) - passed, "classes": classes}))
        return 0
    print(f"{args.out}: {scan['frames']} frames, {len(scan['parts'])} parts ({passed} pass)")
    return 0


def load_bench_frames(folder: Path, limit: int) -> np.ndarray:
    if (folder / "frames.csv").is_file():
        rec = Recording(folder)
        frames = [rec.load_frame(i) for i in range(min(limit, len(rec)))]
    else:
        paths = sorted(folder.glob("*.png"))[:limit] or sorted((folder / "frames").glob("*.png"))[:limit]
        if not paths:
            raise RecordingError(f"{folder}: no PNG frames (give a recording folder or a folder of .png frames)")
        frames = []
        for path in paths:
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise RecordingError(f"{path}: not a readable PNG")
            frames.append(image)
    if len({f.shape for f in frames}) != 1:
        raise RecordingError(f"{folder}: frames differ in size; the benchmark needs one frame size")
    return np.stack(frames)


def time_extraction(frames: np.ndarray, seconds: float = 2.0, batch: int = 8, *, roi: bool = False) -> dict:
    """Profiles per second of the peak search on one core over frames in memory, in their order: the full
    search (PeakExtractor.batch) or, with `roi`, what the pipeline runs (RoiPeaks: windows round the previous
    frame's stripe; ScanBuilder's default).

    `profiles_per_s` is wall-clock over the whole run; on a shared machine the process also waits for
    the CPU, so `cpu_profiles_per_s` (process CPU time) and `best_profiles_per_s` (the fastest pass over
    the frames) say what one core does when it is ours.
    """
    from .peaks import PeakExtractor
    from .roi import RoiPeaks

    cv2.setNumThreads(1)
    extractor = (RoiPeaks if roi else PeakExtractor)(frames.shape[1:], frames.dtype)
    extractor.batch(frames[:batch])  # warm-up: index arrays, caches
    done, best = 0, 0.0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    while True:
        t0 = time.perf_counter()
        for i in range(0, len(frames), batch):
            extractor.batch(frames[i:i + batch])
        best = max(best, len(frames) / (time.perf_counter() - t0))
        done += len(frames)
        wall = time.perf_counter() - wall0
        if wall >= seconds:
            break
    cpu = time.process_time() - cpu0
    return {"profiles_per_s": done / wall, "frame_shape": list(frames.shape[1:]), "cpu_profiles_per_s": done / cpu,
            "best_profiles_per_s": best, "frames_timed": done, "batch": batch, "threads": 1,
            "backend": extractor.backend}


def numpy_cog(frame: np.ndarray) -> np.ndarray:
    """The plain whole-column centre of gravity the issues quote for scale (a baseline, not used)."""
    f = frame.astype(np.float32)
    f -= np.float32(20)
    np.maximum(f, 0, out=f)
    rows = np.arange(frame.shape[0], dtype=np.float32)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return (f * rows).sum(axis=0) / f.sum(axis=0)


def time_interleaved(frames: np.ndarray, seconds: float, batch: int = 8) -> dict:
    """The plain numpy CoG, the pipeline's ROI search and the full search over the same frames, in interleaved
    rounds (one pass over the frames each, in turn) until `seconds` have passed: a loaded machine's share of
    the CPU changes within a run, and each round gives it to all three alike. Per way: frames timed, wall
    and process CPU seconds, the fastest pass (profiles/s)."""
    from .peaks import PeakExtractor
    from .roi import RoiPeaks

    cv2.setNumThreads(1)
    roi = RoiPeaks(frames.shape[1:], frames.dtype)
    full = PeakExtractor(frames.shape[1:], frames.dtype)
    ways = {"cog": lambda part: [numpy_cog(f) for f in part], "roi": roi.batch, "full": full.batch}
    for run in ways.values():
        run(frames[:batch])  # warm-up: index arrays, caches
    roi.reset()
    timed = {name: {"frames": 0, "wall": 0.0, "cpu": 0.0, "best": 0.0} for name in ways}
    start = time.perf_counter()
    while True:
        for name, run in ways.items():
            t0, c0 = time.perf_counter(), time.process_time()
            for i in range(0, len(frames), batch):
                run(frames[i:i + batch])
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            t = timed[name]
            t["frames"] += len(frames)
            t["wall"] += wall
            t["cpu"] += cpu
            t["best"] = max(t["best"], len(frames) / max(wall, 1e-9))
        if time.perf_counter() - start >= seconds:
            break
    timed["backend"] = full.backend
    return timed


def _bench(args) -> int:
    frames = load_bench_frames(args.frames, args.max_frames)
    if not (args.seconds > 0 and np.isfinite(args.seconds)):
        raise StripelineError("--duration must be a positive number of seconds")
    if args.max_frames < 1:
        raise StripelineError("--max-frames must be at least 1")
    # The pipeline's search (the ROI) is the figure; the full search beside it (what a frame costs when the
    # stripe is lost everywhere); the plain numpy CoG is the baseline. All three in interleaved rounds, so a
    # loaded machine shows in each alike; the ratios per CPU second (this process's) beside the wall-clock ones.
    # Frames are taken in their recorded order: the ROI follows the stripe.
    t = time_interleaved(frames, args.seconds)

    def rates(name):
        w = t[name]
        return {"profiles_per_s": w["frames"] / max(w["wall"], 1e-9), "cpu_profiles_per_s": w["frames"] / max(w["cpu"], 1e-9),
                "best_profiles_per_s": w["best"]}

    cog, roi, full = rates("cog"), rates("roi"), rates("full")
    result = {**roi, "frame_shape": list(frames.shape[1:]), "frames_timed": t["roi"]["frames"], "batch": 8, "threads": 1,
              "backend": t["backend"], "search": "roi", "load_average": round(os.getloadavg()[0], 2),
              "numpy_cog_profiles_per_s": cog["profiles_per_s"], "numpy_cog_cpu_profiles_per_s": cog["cpu_profiles_per_s"]}
    result["ratio_to_numpy_cog"] = roi["profiles_per_s"] / cog["profiles_per_s"]
    result["cpu_ratio_to_numpy_cog"] = roi["cpu_profiles_per_s"] / cog["cpu_profiles_per_s"]
    result["full_search"] = {**full, "ratio_to_numpy_cog": full["profiles_per_s"] / cog["profiles_per_s"],
                             "cpu_ratio_to_numpy_cog": full["cpu_profiles_per_s"] / cog["cpu_profiles_per_s"]}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['profiles_per_s']:.0f} profiles/s on {result['frame_shape'][1]}x{result['frame_shape'][0]} frames "
              f"(the pipeline's ROI search, one core, {result['backend']}, batches of {result['batch']}; per CPU second "
              f"{result['cpu_profiles_per_s']:.0f}, best pass {result['best_profiles_per_s']:.0f}); full search "
              f"{full['profiles_per_s']:.0f}; plain numpy CoG {cog['profiles_per_s']:.0f} profiles/s in the same rounds: ROI "
              f"{result['ratio_to_numpy_cog']:.1f}x, full search {result['full_search']['ratio_to_numpy_cog']:.1f}x "
              f"(per CPU second {result['cpu_ratio_to_numpy_cog']:.1f}x and {result['full_search']['cpu_ratio_to_numpy_cog']:.1f}x; "
              f"budget >= 5x; load average {result['load_average']:.1f})")
    return 0

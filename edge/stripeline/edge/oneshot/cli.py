"""`stripeline oneshot`: reconstruct a stereo pair, and the steps before it (rig, colours, pattern, calibrate).

The simulators add their steps (render-dots, render-colours, render) to the same word with `add_steps`."""

from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

import cv2
import numpy as np

from stripeline.proto.argtypes import finite_float, int_range
from stripeline.proto.cliconv import renamed

from ..errors import StripelineError

# The chain of steps before a reconstruction, in the order a user runs them; the simulators add theirs.
# name -> (rank in the chain, one-line summary, function making the step's parser with `func` set)
STEPS_HELP = "each with -h"


class OneshotUsageError(StripelineError):
    """Bad arguments to `stripeline oneshot`."""


def _read_rgb(path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise OneshotUsageError(f"{path}: cannot read this image (missing, or not a format OpenCV reads)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def write_rgb(path, img) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise OneshotUsageError(f"{path}: cannot write the image here")


def size_arg(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", text)
    if not m:
        raise argparse.ArgumentTypeError(f"size must look like 1024x768, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def _emit(args, report: dict, lines: list[str]) -> None:
    if getattr(args, "json", False):
        print(json.dumps(report, indent=1))
    else:
        print("\n".join(lines))


# --- steps ----------------------------------------------------------------------------------------------
def cmd_rig(args) -> int:
    from .model import nominal_rig

    rig = nominal_rig()
    if args.size:
        rig = rig.with_camera_size(*args.size)
    rig.save(args.out)
    print(f"wrote {args.out}: nominal rig (paper 000, Table 2, made self-consistent)")
    return 0


def cmd_calibrate(args) -> int:
    from .calibrate import calibrate, load_captures
    from .model import Rig

    initial = Rig.load(args.rig)
    obs = load_captures(args.manifest)
    t0 = time.perf_counter()
    rig = calibrate(initial, obs, fit_tilt=args.tilt, init=args.init)
    rig.report["time_s"] = round(time.perf_counter() - t0, 3)
    rig.save(args.out)
    r = rig.report
    lines = [f"calibrated from {r['dots']} dots in {r['views']} views -> {args.out}",
             f"mean E1 {r['E1_mean_mm']:.3f} mm, E2 {r['E2_mean_mm']:.3f} mm, E3 {r['E3_mean_mm']:.3f} mm "
             f"(initial guess '{r['initial_guess']}': {r['initial_E_mean_mm']:.2f} mm)",
             f"{'parameter':10s} {'value':>14s} {'sigma':>12s}"]
    lines += [f"{n:10s} {v['value']:14.6f} {v['sigma']:12.6f}" for n, v in r["parameters"].items()]
    _emit(args, r, lines)
    return 0


TRIAL_NAME = re.compile(r"r(\d{1,3})_g(\d{1,3})_b(\d{1,3})(?:_.*)?\.(png|jpg|jpeg|bmp|tif|tiff)$", re.I)


def cmd_colours(args) -> int:
    from .colours import ColourError, ColourStats, merge_stats, sample_points, select_colours

    d = Path(args.trials)
    if not d.is_dir():
        raise OneshotUsageError(f"{d}: not a directory of trial images")
    stats, skipped = [], []
    for f in sorted(d.iterdir()):
        m = TRIAL_NAME.match(f.name)
        if not m:
            continue
        rgb = tuple(int(m.group(i)) for i in (1, 2, 3))
        try:
            stats.append(ColourStats.from_samples(rgb, sample_points(_read_rgb(f), args.points)))
        except ColourError:
            skipped.append(f.name)  # too dark to sample: not a usable colour
    if not stats:
        raise OneshotUsageError(f"{d}: no trial images named like r180_g130_b000_cam1.png")
    table = select_colours(merge_stats(stats), count=args.count)
    Path(args.out).write_text(json.dumps(table.to_dict(), indent=1) + "\n")
    report = {"trials": len(stats), "too_dark": len(skipped), "selected": [e.to_dict() for e in table.entries]}
    lines = [f"{len(stats)} trial images ({len(skipped)} too dark); selected {len(table)} colours -> {args.out}",
             f"{'colour':10s} {'R,G,B':>13s} {'H min':>6s} {'mean':>6s} {'max':>6s} {'S mean':>7s} {'V mean':>7s}"]
    for e in table.entries:
        lines.append(f"{e.name:10s} {','.join(map(str, e.rgb)):>13s} {e.hue[0] % 1:6.3f} {e.hue[1]:6.3f} "
                     f"{e.hue[2] % 1:6.3f} {e.sat[1]:7.3f} {e.val[1]:7.3f}" + ("  (by saturation)" if e.achromatic else ""))
    _emit(args, report, lines)
    return 0


def cmd_pattern(args) -> int:
    from .colours import ColourTable
    from .pattern import Pattern, debruijn_pattern, paper_pattern

    table = ColourTable.from_dict(_load_json(args.colours), args.colours)
    if args.from_image:
        pat = Pattern.load(args.from_image, table)
    elif args.kind == "paper":
        pat = paper_pattern(table, args.count or 66, args.width, args.gap, args.projector[0], args.projector[1])
    else:
        pat = debruijn_pattern(table, args.window, args.count, args.width, args.gap, *args.projector)
    pat.save(args.out)
    if args.image:
        write_rgb(args.image, pat.to_image())
    win = f", every {pat.window} neighbours name the position" if pat.window else ", repeating (needs camera II)"
    print(f"wrote {args.out}: {len(pat)} stripes in {len(table)} colours ({pat.kind}{win})")
    return 0


def cmd_reconstruct(args) -> int:
    from .colours import ColourTable
    from .match import MatchParams
    from .model import Rig
    from .pattern import Pattern
    from .ply import write_ply
    from .reconstruct import Reconstructor

    rig = Rig.load(args.calib)
    colours = ColourTable.from_dict(_load_json(args.colours), args.colours) if args.colours else None
    pat = Pattern.load(args.pattern, colours)
    params = MatchParams(z_range=tuple(args.z_range), centre_tol=None if args.paper_check else 1.5)
    rec = Reconstructor(rig, pat, params, use_code=not args.no_code)
    cloud = rec.run(_read_rgb(args.cam1), _read_rgb(args.cam2))
    write_ply(args.out, cloud.points, cloud.colour, cloud.stripe)
    r = dict(cloud.report, out=str(args.out))
    lines = [f"{r['points']} points -> {args.out}",
             f"stripes seen {r['stripes_seen']}, matched {r['stripes_matched']} "
             f"({r['matched_by_code']} by code), conflicts removed {r['conflicts_removed']}",
             f"time {r['time_s']['total'] * 1000:.1f} ms"]
    _emit(args, r, lines)
    return 0


def _load_json(path):
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise OneshotUsageError(f"{path}: file not found") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise OneshotUsageError(f"{path}: not readable JSON ({exc})") from None


# --- argument parsing -------------------------------------------------------------------------------------
def step_parser(name: str, description: str) -> argparse.ArgumentParser:
    return argparse.ArgumentParser(prog=f"stripeline oneshot {name}", description=description)


def _rig_parser():
    p = step_parser("rig", "Write the nominal rig description (27 parameters and sensor sizes).")
    p.add_argument("--out", required=True)
    p.add_argument("--size", type=size_arg, help="camera pixel count, e.g. 512x384 (same sensor)")
    p.set_defaults(func=cmd_rig)
    return p


def _calibrate_parser():
    p = step_parser("calibrate", "Fit the 27 rig parameters to dot captures (minimise E1, E2, E3).")
    p.add_argument("manifest", help="manifest.json of the captures (see docs/oneshot.md)")
    renamed(p, "--calib", "--rig", required=True, dest="rig", help="initial guess: a rig description (stripeline oneshot rig)")
    p.add_argument("--out", required=True, help="calibrated rig file to write")
    p.add_argument("--tilt", action="store_true", help="also fit the panel's tilt (two more parameters)")
    p.add_argument("--init", choices=("rig", "opencv"), default="rig",
                   help="initial guess: the rig description, or each camera as OpenCV calibrates it")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_calibrate)
    return p


def _colours_parser():
    p = step_parser("colours", "Select non-overlapping colours from trial images (paper's Table 1).")
    p.add_argument("trials", help="directory of images named r<R>_g<G>_b<B>[_anything].png")
    p.add_argument("--out", required=True, help="colour table to write")
    p.add_argument("--count", type=int_range(1, 256), help="how many colours (default: as many as fit, the paper's rule)")
    p.add_argument("--points", type=int_range(1, 10_000), default=15, help="sample points per image (paper: 15)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_colours)
    return p


def _pattern_parser():
    p = step_parser("pattern", "Make a stripe pattern (paper's repeating one, De Bruijn, or from an image).")
    p.add_argument("--colours", required=True, help="colour table (stripeline oneshot colours)")
    p.add_argument("--out", required=True, help="pattern JSON to write")
    p.add_argument("--kind", choices=("paper", "debruijn"), default="paper")
    p.add_argument("--count", type=int_range(1, 4096), help="stripes (paper: 66; De Bruijn: as many as fit)")
    p.add_argument("--width", type=int_range(1, 1024, "px"), default=8, help="stripe width, projector pixels")
    p.add_argument("--gap", type=int_range(0, 1024, "px"), default=7, help="gap between stripes, projector pixels")
    p.add_argument("--window", type=int_range(1, 8), default=3, help="De Bruijn window n")
    p.add_argument("--projector", type=size_arg, default=(1024, 768))
    p.add_argument("--image", help="also write the projector image (PNG)")
    p.add_argument("--from-image", help="read the stripe sequence from an image of what was projected")
    p.set_defaults(func=cmd_pattern)
    return p


EDGE_STEPS = {
    "rig": (10, "write the nominal rig description (initial guess for calibrate; truth for renders)", _rig_parser),
    "calibrate": (30, "fit the 27 parameters to the captures (E1, E2, E3 reported)", _calibrate_parser),
    "colours": (50, "select the pattern's colours from trial images (paper's Table 1)", _colours_parser),
    "pattern": (60, "make the stripe pattern (paper: 66 stripes in six colours; or De Bruijn)", _pattern_parser),
}


def _usage(steps: dict) -> str:
    return ("stripeline oneshot CAM1 CAM2 --calib RIG --pattern PATTERN --out cloud.ply [--json]\n"
            "       stripeline oneshot CAM --procam CAL --pattern PATTERN.png --out cloud.ply [--json] (one camera)\n"
            f"       stripeline oneshot {{{','.join(_chain(steps))}}} ... ({STEPS_HELP})")


def _description(steps: dict) -> str:
    lines = ["One-shot colour-stripe reconstruction with a projector and two cameras (paper 000), or one camera",
             "and a procam calibration.", "", "The chain, each step its own command:"]
    # Ranks under 100 are the two-camera chain; from 100 the one-camera path's steps, listed after it.
    lines += [f"  {name:15s} {steps[name][1]}" for name in _chain(steps) if steps[name][0] < ONE_CAMERA_RANK]
    lines.append(f"  {'CAM1 CAM2':15s} reconstruct: decode, match, triangulate, write a binary PLY")
    lines += [f"  {name:15s} {steps[name][1]}" for name in _chain(steps) if steps[name][0] >= ONE_CAMERA_RANK]
    lines.append(f"  {'CAM --procam':15s} one camera, procam calibration: decode, triangulate column planes, PLY")
    return "\n".join(lines)


ONE_CAMERA_RANK = 100


def _chain(steps: dict) -> list[str]:
    return sorted(steps, key=lambda name: steps[name][0])


def _reconstruct_parser(steps: dict) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stripeline oneshot", usage=_usage(steps), description=_description(steps),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cam1", help="image of camera I (points come from it)")
    p.add_argument("cam2", help="image of camera II (checks the matches)")
    p.add_argument("--calib", required=True, help="calibrated rig file")
    p.add_argument("--pattern", required=True, help="pattern JSON, or an image of it (then --colours)")
    p.add_argument("--colours", help="colour table, when the pattern is given as an image")
    p.add_argument("--out", required=True, help="binary PLY to write")
    p.add_argument("--z-range", type=finite_float(-1e5, 1e5, "mm"), nargs=2, default=(-100.0, 250.0), metavar=("ZMIN", "ZMAX"),
                   help="working volume in world z, mm")
    p.add_argument("--paper-check", action="store_true",
                   help="check matches by camera II's colour alone, as the paper (no centre residual)")
    p.add_argument("--no-code", action="store_true", help="ignore a De Bruijn code: match as the paper")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_reconstruct)
    return p




def cmd_single(args) -> int:
    from .ply import write_ply
    from .procam import ProcamCalibration
    from .single import SingleReconstructor, load_pattern
    from .colours import ColourTable

    cal = ProcamCalibration.load(args.procam)
    colours = ColourTable.from_dict(_load_json(args.colours), args.colours) if args.colours else None
    pat = load_pattern(args.pattern, colours)
    if not args.camera_gamma > 0 or args.camera_gamma > 5:
        raise OneshotUsageError(f"--camera-gamma must be in (0, 5], got {args.camera_gamma}")
    rec = SingleReconstructor(cal, pat, camera_gamma=args.camera_gamma, depth_range=tuple(args.depth_range),
                              min_confidence=args.min_confidence)
    white = _read_rgb(args.white) if args.white else None
    off = _read_rgb(args.off) if args.off else None
    if off is not None and white is None:
        raise OneshotUsageError("--off needs --white too (albedo is white minus off)")
    cloud = rec.run(_read_rgb(args.cam), white, off)
    write_ply(args.out, cloud.points, cloud.colour, cloud.feature,
              comment="stripeline one-camera point cloud, camera frame, units mm; stripe = projector edge/stripe")
    r = dict(cloud.report, out=str(args.out))
    lines = [f"{r['points']} points -> {args.out}",
             f"{r['pattern']} pattern: {r['features_decoded']} of {r['features_found']} readable features decoded "
             f"({100 * r['decoded_share']:.1f} %), albedo by {r['albedo']}",
             f"time {r['time_s']['total'] * 1000:.1f} ms"]
    _emit(args, r, lines)
    return 0


def _single_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stripeline oneshot",
                                usage="stripeline oneshot CAM --procam CAL --pattern PATTERN.png --out cloud.ply [--json]",
                                description="One camera and a projector with a procam calibration (OpenCV YAML/JSON, "
                                            "plain JSON or Bouguet .m): decode a colour- or transition-coded pattern "
                                            "and triangulate projector column planes (docs/oneshot.md).")
    p.add_argument("cam", help="the camera's image of the scene lit by the pattern")
    p.add_argument("--procam", required=True, help="projector-camera calibration (.yml/.yaml/.xml/.json/.m)")
    p.add_argument("--pattern", required=True, help="the image that was projected (or a pattern JSON)")
    p.add_argument("--colours", help="colour table for a colour-stripe pattern (default: from the pattern image)")
    p.add_argument("--out", required=True, help="binary PLY to write (camera frame, mm)")
    p.add_argument("--white", help="the scene under full white from the projector (per-pixel albedo)")
    p.add_argument("--off", help="the scene with the projector dark (ambient), with --white")
    p.add_argument("--camera-gamma", type=finite_float(0.1, 10), default=1.0, help="camera encodes linear ** (1/gamma) (default 1)")
    p.add_argument("--depth-range", type=finite_float(0, 1e5, "mm"), nargs=2, default=(50.0, 5000.0), metavar=("ZMIN", "ZMAX"),
                   help="keep points with camera depth in this range, mm")
    p.add_argument("--min-confidence", type=finite_float(0, 1), default=0.0, help="drop decoded features below this confidence (0..1)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_single)
    return p


def dispatch(args) -> int:
    argv = list(args.rest)
    steps = args.oneshot_steps
    if argv and argv[0] in steps:
        sub = steps[argv[0]][2]().parse_args(argv[1:])
    elif any(a == "--procam" or a.startswith("--procam=") for a in argv):  # one camera: its own arguments
        sub = _single_parser().parse_args(argv)
    else:
        sub = _reconstruct_parser(steps).parse_args(argv)
    return sub.func(sub)


def register(subparsers) -> None:
    steps = dict(EDGE_STEPS)
    p = subparsers.add_parser("oneshot", help="one-shot colour-stripe reconstruction (paper 000) and its steps",
                              usage=_usage(steps), description=_description(steps),
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    # The steps and the reconstruction share one command word, so the rest is parsed here.
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    p.set_defaults(func=dispatch, oneshot_steps=steps)


def add_steps(subparsers, more: dict) -> None:
    """Add steps to `stripeline oneshot` (registered first by `register`): name -> (rank, summary, parser maker)."""
    parser = subparsers.choices["oneshot"]
    steps = parser.get_default("oneshot_steps")
    steps.update(more)
    parser.usage, parser.description = _usage(steps), _description(steps)

"""The simulators' steps inside the station's commands: `calibrate render`, `oneshot render*`, `mcu emulate`.

Each renders or emulates what a real station would capture, so every later step can be tried (and
checked against ground truth) without hardware. The edge registers each command word; these add leaves.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from stripeline.proto.argtypes import finite_float, int_range
from stripeline.proto.cliconv import renamed

# ---- calibrate render ----------------------------------------------------------------------------


def register_calibrate(subparsers) -> None:
    from stripeline.edge.calib.board import SPEC_HELP
    from stripeline.edge.calib.cli import calibrate_steps

    p = calibrate_steps(subparsers).add_parser(
        "render", help="render a simulated calibration session with ground truth (to try the steps)")
    # --out is the folder (the conventions' name); a bare DIR, the old form, still works
    p.add_argument("out_dir", metavar="DIR", nargs="?", help=argparse.SUPPRESS)
    p.add_argument("--out", metavar="DIR", help="folder to render the session into (created)")
    p.add_argument("--board", default="chessboard:9x6:25", help=SPEC_HELP)
    p.add_argument("--model", choices=("brown", "division"), default="brown", help="distortion of the simulated lens")
    p.add_argument("--grey", action="store_true", help="monochrome images (default: colour, red laser)")
    p.add_argument("--seed", type=int_range(0, 2**32 - 1), default=1)
    p.add_argument("--json", action="store_true", help="print the ground truth as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress messages on standard error")
    p.set_defaults(func=calibrate_render)


def calibrate_render(args) -> int:
    from stripeline.edge.calib.board import Board
    from stripeline.edge.calib.cli import emit_report, step_progress

    from .calib_render import write_station_set

    from stripeline.proto.errors import UsageError

    if (args.out is None) == (args.out_dir is None):
        raise UsageError("calibrate render: give the folder to render into once, as --out DIR")
    args.out_dir = args.out or args.out_dir
    board = Board.parse(args.board)
    progress = step_progress(args)
    if progress:
        progress(f"rendering a calibration session into {args.out_dir}")
    truth = write_station_set(args.out_dir, board.spec, model=args.model, colour=not args.grey, seed=args.seed)
    files = truth["files"]
    b, d = board.spec, args.out_dir
    laser = " ".join(f"{d}/{on},{d}/{off}" for on, off in files["laser"])
    text = "\n".join([
        f"rendered into {d} (ground truth in {d}/truth.json); try:",
        f"  stripeline calibrate camera {d}/camera_*.png --board {b} --model {args.model} --out {d}/calibration.json",
        f"  stripeline calibrate laser-plane {laser} --board {b} --calib {d}/calibration.json",
        f"  stripeline calibrate motion {' '.join(f'{d}/{f}' for f in files['motion'])} --counts "
        f"{' '.join(str(c) for c in truth['counts'])} --board {b} --calib {d}/calibration.json",
        f"  stripeline calibrate belt {' '.join(f'{d}/{f}' for f in files['belt'])} --board {b} --thickness "
        f"{truth['thickness_mm']:g} --calib {d}/calibration.json",
        f"  stripeline calibrate check {d}/calibration.json"])
    emit_report(args, truth, text)
    return 0


# ---- oneshot render-dots, render-colours, render ---------------------------------------------------


def register_oneshot(subparsers) -> None:
    from stripeline.edge.oneshot.cli import add_steps

    add_steps(subparsers, {
        "render-dots": (20, "render the calibration captures: a 9x9 dot grid on a panel at 16 heights",
                        _render_dots_parser),
        "render-colours": (40, "render the colour trials (R, G, B in 11 levels: 1,331 colours per camera)",
                           _render_colours_parser),
        "render": (70, "render a scene lit by the pattern, both cameras, with ground truth", _render_parser),
        "render-procam": (110, "render one camera + projector: procam calibration, pattern, captures, truth",
                          _render_procam_parser),
    })


def _render_procam_parser():
    from .procam_render import step_parser

    return step_parser()


def heights_arg(text: str) -> list[float]:
    """'0:150:10' (start:stop:step, stop included) or '0,10,20'."""
    try:
        if ":" in text:
            a, b, c = (float(x) for x in text.split(":"))
            return list(np.arange(a, b + c / 2, c))
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"heights must be start:stop:step or a comma list, got {text!r}") from None


def _render_dots_parser() -> argparse.ArgumentParser:
    from stripeline.edge.oneshot.cli import size_arg, step_parser

    p = step_parser("render-dots", "Render the calibration captures (dot grid, panel heights).")
    renamed(p, "--calib", "--rig", required=True, dest="rig", help="the rig to render with (the truth)")
    p.add_argument("--out", required=True, help="directory for the images and manifest.json")
    p.add_argument("--heights", type=heights_arg, default=heights_arg("0:150:10"), help="panel heights, mm")
    p.add_argument("--size", type=size_arg, help="camera pixel count, e.g. 512x384")
    p.add_argument("--noise", type=finite_float(0, 255, "counts"), default=2.0, help="camera noise, counts (sigma)")
    p.add_argument("--tilt", type=finite_float(-10, 10), nargs=2, default=(0.0, 0.0), metavar=("DZDX", "DZDY"))
    p.add_argument("--seed", type=int_range(0, 2**32 - 1), default=0)
    p.add_argument("--quiet", action="store_true", help="no progress on standard error")
    p.set_defaults(func=oneshot_render_dots)
    return p


def _render_colours_parser() -> argparse.ArgumentParser:
    from stripeline.edge.oneshot.cli import step_parser

    p = step_parser("render-colours", "Render colour trials: stripes of each input colour.")
    renamed(p, "--calib", "--rig", required=True, dest="rig", help="the rig to render with")
    p.add_argument("--out", required=True)
    p.add_argument("--levels", type=int_range(2, 256), default=11, help="levels per component (paper: 11)")
    p.add_argument("--noise", type=finite_float(0, 255, "counts"), default=1.5)
    p.set_defaults(func=oneshot_render_colours)
    return p


def _render_parser() -> argparse.ArgumentParser:
    from stripeline.edge.oneshot.cli import size_arg, step_parser

    p = step_parser("render", "Render a scene lit by the pattern in both cameras, with ground truth.")
    renamed(p, "--calib", "--rig", required=True, dest="rig", help="the rig to render with")
    p.add_argument("--pattern", required=True)
    p.add_argument("--scene", help="scene JSON (default: plane, sphere, box and cylinder)")
    p.add_argument("--out", required=True)
    p.add_argument("--size", type=size_arg)
    p.add_argument("--quiet", action="store_true", help="no progress on standard error")
    p.set_defaults(func=oneshot_render)
    return p


def oneshot_render_dots(args) -> int:
    from stripeline.edge.oneshot.model import Rig

    from .oneshot_render import render_dot_captures

    rig = Rig.load(args.rig)
    if args.size:
        rig = rig.with_camera_size(*args.size)
    from stripeline.edge.progress import Progress

    with Progress("oneshot render-dots", total=2 * len(args.heights), enabled=not args.quiet) as progress:
        man = render_dot_captures(rig, args.out, args.heights, noise=args.noise, seed=args.seed,
                                  tilt=tuple(args.tilt), progress=progress)
    print(f"wrote {len(man['views'])} views x 2 cameras and manifest.json to {args.out}")
    return 0


def oneshot_render_colours(args) -> int:
    from stripeline.edge.oneshot.cli import write_rgb
    from stripeline.edge.oneshot.colours import LEVELS
    from stripeline.edge.oneshot.model import Rig

    from .oneshot_render import Plane, Scene, render_colour_trials

    rig = Rig.load(args.rig)
    levels = np.array(LEVELS) if args.levels == len(LEVELS) else \
        np.round(np.linspace(0, 255, args.levels)).astype(int)
    cols = list(itertools.product(levels, repeat=3))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = Scene([Plane((0, 0, 0), (0, 0, 1), (0.85, 0.85, 0.85))], noise=args.noise, supersample=1)
    for cam in ("cam1", "cam2"):
        for rgb, img in render_colour_trials(rig, cols, scene, cam):
            write_rgb(out / f"r{rgb[0]:03d}_g{rgb[1]:03d}_b{rgb[2]:03d}_{cam}.png", img)
    print(f"wrote {2 * len(cols)} trial images to {out}")
    return 0


def oneshot_render(args) -> int:
    from stripeline.edge.oneshot.cli import write_rgb
    from stripeline.edge.oneshot.model import Rig
    from stripeline.edge.oneshot.pattern import Pattern

    from .oneshot_render import Scene, demo_scene, projector_depth, render

    rig = Rig.load(args.rig)
    if args.size:
        rig = rig.with_camera_size(*args.size)
    pat = Pattern.load(args.pattern)
    scene = Scene.load(args.scene) if args.scene else demo_scene()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from stripeline.edge.progress import Progress

    img = pat.to_image()
    with Progress("oneshot render", total=3, enabled=not args.quiet) as progress:
        progress.start("the projector's depth map")
        dm = projector_depth(rig, scene)
        progress.step("projector depth")
        for cam in ("cam1", "cam2"):
            progress.start(f"rendering {cam}")
            cap = render(rig, scene, img, cam, dm)
            write_rgb(out / f"{cam}.png", cap.image)
            np.savez_compressed(out / f"{cam}_truth.npz", points=cap.points.astype(np.float32),
                                proj_u=cap.proj_u.astype(np.float32), object_id=cap.object_id.astype(np.int16))
            progress.step(f"{cam}.png")
    print(f"wrote {out}/cam1.png, cam2.png and their ground truth (*_truth.npz)")
    return 0


# ---- mcu emulate -----------------------------------------------------------------------------------


def register_mcu(subparsers) -> None:
    from stripeline.edge.link.cli import mcu_actions

    em = mcu_actions(subparsers).add_parser(
        "emulate", help="run the emulated MCU (real firmware in s51, conveyor plant) and print its pty for -e; "
                        "paced to real time")
    renamed(em, "--duration", "--seconds", dest="seconds", type=finite_float(0, 1e7, "s", lo_open=True), default=600.0,
            help="how long to run, s (simulated = wall seconds)")
    em.add_argument("--firmware", type=Path, metavar="IHX",
                    help="firmware image to run (default: $STRIPELINE_FIRMWARE, else the one packaged with the "
                         "simulators by `make -C mcu`)")
    em.set_defaults(func=mcu_emulate)


def mcu_emulate(args) -> int:
    from .hil import EmulatedMcu
    from .plant import Part, Scenario

    sc = Scenario(parts=[Part(30.0, 80.0, f"part{i}") for i in range(50)], start_mm=10.0)
    with EmulatedMcu(sc, realtime=True, firmware=args.firmware) as station:
        print(f"emulated MCU on {station.url} (try: stripeline mcu -e {station.url} status); Ctrl-C stops it",
              flush=True)
        station.wait_until(args.seconds, timeout=args.seconds + 60)
    return 0

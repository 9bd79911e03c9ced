"""`stripeline calibrate ...`: camera, laser-plane, motion, belt and check, each with a report (text or --json).

The simulators add `calibrate render` (a rendered session with ground truth) to the same word."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stripeline.proto.argtypes import finite_float
from stripeline.proto.cli import command_group
from stripeline.proto.cliconv import renamed

from ..calibration import Calibration
from ..errors import CalibrationError
from ..files import writable_file
from .board import SPEC_HELP, Board
# emit_report and step_progress are also the simulators' steps' (sim/cli.py imports them from here).
from .report import emit_report, jsonable, step_progress


def calibrate_steps(subparsers):
    """The sub-parsers of `stripeline calibrate`, shared with the simulators' `render` step."""
    return command_group(subparsers, "calibrate", dest="step", metavar="STEP",
                         help="calibrate the station: camera, laser plane, motion, belt; check a file",
                         description="Calibration steps; each writes or updates a calibration.json and prints a "
                                     "quality report (docs/calibration.md).")


def register(subparsers) -> None:
    steps = calibrate_steps(subparsers)

    def common(p, board=True, camera=True):
        if board:
            p.add_argument("--board", required=True, help=SPEC_HELP)
        if camera:
            renamed(p, "--calib", "--camera", required=True, dest="camera", metavar="FILE",
                    help="calibration file with the camera (from 'calibrate camera')")
            p.add_argument("--out", metavar="FILE", help="where to write the updated calibration (default: --calib)")
        p.add_argument("--json", action="store_true", help="machine-readable report on standard output")
        p.add_argument("--quiet", action="store_true", help="no progress messages on standard error")

    p = steps.add_parser("camera", help="intrinsics from views of a board (Zhang's method)")
    p.add_argument("images", nargs="+", metavar="IMAGE")
    common(p, camera=False)
    p.add_argument("--model", choices=("brown", "division"), default="brown",
                   help="distortion model: OpenCV's Brown (k1 k2 p1 p2 k3) or HALCON's one-parameter division (kappa)")
    p.add_argument("--out", required=True, metavar="FILE", help="calibration file to write (updated if it exists)")
    p.add_argument("--fix-aspect", action="store_true", help="fx = fy (square pixels)")
    p.add_argument("--fix-k3", action="store_true", help="Brown: keep k3 = 0 (few or frontal views)")
    p.add_argument("--max-tilt", type=finite_float(0, 90, "deg", lo_open=True), default=75.0, metavar="DEG",
                   help="reject views whose board is more oblique than this (default 75)")
    p.add_argument("--pattern-model", action="store_true", help="replace corners by their pattern model (paper 002)")
    p.set_defaults(func=_camera)

    p = steps.add_parser("laser-plane", help="the light sheet from the laser on the plate at two or more poses")
    p.add_argument("images", nargs="+", metavar="ON[,OFF]",
                   help="laser-on image of each pose, optionally with its laser-off image after a comma")
    common(p)
    p.add_argument("--max-rms", type=finite_float(0, 100, "mm", lo_open=True), default=0.5, metavar="MM",
                   help="refuse a plane whose residual RMS exceeds this (default 0.5 mm)")
    p.add_argument("--inlier", type=finite_float(0, 100, "mm", lo_open=True), default=0.5, metavar="MM", help="RANSAC inlier distance (default 0.5 mm)")
    p.add_argument("--pattern-model", action="store_true", help="pattern-model the corners before each pose")
    p.set_defaults(func=_laser_plane)

    p = steps.add_parser("motion", help="motion per encoder count from the plate at two or more counts")
    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument("--counts", nargs="+", type=finite_float(-2**53, 2**53, "counts"), required=True, metavar="N", help="encoder count of each image")
    common(p)
    p.add_argument("--pattern-model", action="store_true", help="pattern-model the corners before each pose")
    p.set_defaults(func=_motion)

    p = steps.add_parser("belt", help="the belt plane (height 0): plate lying on the belt, or laser on the bare belt")
    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument("--board", help=SPEC_HELP + " (plate method)")
    p.add_argument("--thickness", type=finite_float(0, 100, "mm"), default=0.0, metavar="MM", help="plate thickness (plate method)")
    p.add_argument("--laser", action="store_true",
                   help="images show the laser on the bare belt (needs laser_plane and motion_per_count)")
    renamed(p, "--calib", "--camera", required=True, dest="camera", metavar="FILE",
            help="calibration file to start from")
    p.add_argument("--out", metavar="FILE", help="where to write (default: --calib)")
    p.add_argument("--json", action="store_true", help="machine-readable report on standard output")
    p.add_argument("--quiet", action="store_true", help="no progress messages on standard error")
    p.add_argument("--pattern-model", action="store_true", help="pattern-model the corners before each pose")
    p.set_defaults(func=_belt)

    p = steps.add_parser("check", help="validate a calibration file: what is missing or implausible")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--json", action="store_true", help="machine-readable report on standard output")
    p.add_argument("--quiet", action="store_true", help="accepted for symmetry; check prints no progress")
    p.set_defaults(func=_check)

    from .procam_cli import add_parser as add_procam  # one camera + projector (oneshot's procam format)

    add_procam(steps)
    from ..colour.rig_cli import add_parser as add_colour_rig  # the colour head's rig-to-belt transform

    add_colour_rig(steps)


# ---- helpers ---------------------------------------------------------------------------------

def _save(calib: Calibration, path) -> None:
    """Validate the combined result as the loader will, then write it."""
    Calibration.from_dict(calib.to_dict(), require=(), source=str(path))
    calib.save(path)


def _summary(report: dict, keys) -> dict:
    return {k: jsonable(report[k]) for k in keys if k in report}


def _check_out(path) -> None:
    """Refuse a folder (or a path through a file) as --out before any work, not after it."""
    writable_file(path, CalibrationError, "calibration file (--out)")


def _load_base(args) -> Calibration:
    _check_out(args.out or args.camera)
    if not Path(args.camera).exists():
        raise CalibrationError(f"{args.camera}: calibration file not found; run 'stripeline calibrate camera ... "
                               f"--out {args.camera}' first")
    return Calibration.load(args.camera, require=())


# ---- steps -------------------------------------------------------------------------------------

def _camera(args) -> int:
    from .camera import calibrate_camera
    from .detect import load_and_detect

    board = Board.parse(args.board)
    _check_out(args.out)
    progress = step_progress(args)
    dets = load_and_detect(args.images, board, progress)
    result = calibrate_camera(dets, args.model, fix_aspect=args.fix_aspect, fix_k3=args.fix_k3,
                              max_tilt_deg=args.max_tilt, pattern_model=args.pattern_model, progress=progress)
    new = result.calibration
    report = result.report() | {"board": board.spec, "out": args.out, "pattern_model": args.pattern_model}
    out = Path(args.out)
    if out.exists():
        try:
            old = Calibration.load(out, require=())
        except CalibrationError:
            old = None
        if old is not None:
            # Keep what the other steps measured; they used the old camera and may need redoing.
            new.laser_plane, new.belt_plane, new.motion_per_count = old.laser_plane, old.belt_plane, old.motion_per_count
            new.quality, new.extras = dict(old.quality), dict(old.extras)
            if old.laser_plane is not None or old.belt_plane is not None or old.motion_per_count is not None:
                report["note"] = (f"{out} kept its laser plane, belt and motion, measured with the previous camera; "
                                  f"re-run those steps")
    new.quality["camera"] = _summary(report, ("model", "rms_px", "views_used", "views_rejected", "board",
                                              "coverage_fraction", "pattern_model", "f_rel_sigma"))
    _save(new, out)
    emit_report(args, report, _camera_text(report))
    return 0


def _camera_text(r: dict) -> str:
    lines = [f"camera ({r['model']}, {r['board']}): RMS {r['rms_px']:.4f} px from {r['views_used']} views, "
             f"{r['views_rejected']} rejected",
             f"  fx {r['fx']:.3f}  fy {r['fy']:.3f}  cx {r['cx']:.3f}  cy {r['cy']:.3f}  px"]
    if r["model"] == "division":
        lines.append(f"  division kappa {r['division_kappa']:.6f} (Brown fit RMS {r['brown_rms_px']:.4f} px)")
    else:
        lines.append("  dist k1 k2 p1 p2 k3: " + " ".join(f"{v:.6g}" for v in r["dist_coeffs"]))
    if r.get("sigma_fx_fy_cx_cy"):
        lines.append("  std fx fy cx cy: " + " ".join(f"{v:.3f}" for v in r["sigma_fx_fy_cx_cy"]) + " px")
    lines.append("  per view RMS px: " + ", ".join(f"{v['name']} {v['rms_px']:.3f}" for v in r["per_view"]))
    for rej in r["rejected"]:
        lines.append(f"  rejected {rej['name']}: {rej['reason']}")
    for o in r.get("outlier_views", ()):
        lines.append(f"  warning: outlier view {o['name']}: RMS {o['rms_px']:.3f} px is {o['times_median']:g}x the "
                     f"other views' median {o['median_rms_px']:.3f} px (the board moved, or the view is blurred or "
                     f"mis-detected); retake it or leave it out")
    lines.append(f"  coverage (corners per cell, {r['coverage_fraction'] * 100:.0f}% of cells):")
    for row in r["coverage_map"]:
        lines.append("    " + " ".join(f"{c:3d}" if c else "  ." for c in row))
    if r.get("note"):
        lines.append(f"  note: {r['note']}")
    lines.append(f"  written to {r['out']}")
    return "\n".join(lines)


def _pairs(items):
    pairs = []
    for item in items:
        on, _, off = item.partition(",")
        pairs.append((on, off or None))
    return pairs


def _laser_plane(args) -> int:
    from .laser_plane import calibrate_laser_plane

    board = Board.parse(args.board)
    calib = _load_base(args)
    plane, report = calibrate_laser_plane(_pairs(args.images), board, calib, max_rms_mm=args.max_rms,
                                          inlier_mm=args.inlier, pattern_model=args.pattern_model,
                                          progress=step_progress(args))
    calib.laser_plane = plane
    calib.quality["laser_plane"] = _summary(report, ("residual_rms_mm", "points", "views_used", "views_rejected"))
    out = args.out or args.camera
    _save(calib, out)
    text = [f"laser plane: residual RMS {report['residual_rms_mm']:.4f} mm (max {report['residual_max_mm']:.3f}) over "
            f"{report['points']} points from {report['views_used']} views ({report['points_rejected']} outliers)",
            f"  normal {np.round(plane.normal, 6).tolist()}  d {plane.d:.4f} mm; "
            f"{report['angle_to_optical_axis_deg']:.2f} deg to the optical axis"]
    text += [f"  {v['name']}: {v['points']} points, line RMS {v['line_rms_mm']:.4f} mm" for v in report["per_view"]]
    text += [f"  rejected {r['name']}: {r['reason']}" for r in report["rejected"]]
    text.append(f"  written to {out}")
    emit_report(args, report | {"out": str(out)}, "\n".join(text))
    return 0


def _motion(args) -> int:
    from .motion import calibrate_motion

    board = Board.parse(args.board)
    calib = _load_base(args)
    motion, report = calibrate_motion(args.images, args.counts, board, calib, pattern_model=args.pattern_model,
                                      progress=step_progress(args))
    calib.motion_per_count = motion
    calib.quality["motion"] = _summary(report, ("mm_per_count", "mm_per_count_sigma", "views_used", "max_rotation_deg"))
    out = args.out or args.camera
    _save(calib, out)
    text = [f"motion: {report['mm_per_count'] * 1000:.4f} +- {report['mm_per_count_sigma'] * 1000:.4f} um/count "
            f"({report['relative_sigma'] * 100:.3f} %) from {report['views_used']} views",
            f"  vector {np.round(motion, 8).tolist()} mm/count (camera frame); plate turned "
            f"{report['max_rotation_deg']:.3f} deg"]
    text += [f"  warning: {w}" for w in report["warnings"]]
    text += [f"  rejected {r['name']}: {r['reason']}" for r in report["rejected"]]
    text.append(f"  written to {out}")
    emit_report(args, report | {"out": str(out)}, "\n".join(text))
    return 0


def _belt(args) -> int:
    from .belt import BeltError, belt_from_laser, belt_from_plate

    calib = _load_base(args)
    progress = step_progress(args)
    if args.laser:
        pairs = _pairs(args.images)
        plane, report = belt_from_laser([p[0] for p in pairs], calib, offs=[p[1] for p in pairs], progress=progress)
    else:
        if not args.board:
            raise BeltError("give --board (plate lying on the belt) or --laser (laser on the bare belt)")
        plane, report = belt_from_plate(args.images, Board.parse(args.board), calib, thickness_mm=args.thickness,
                                        pattern_model=args.pattern_model, progress=progress)
    calib.belt_plane = plane
    calib.quality["belt"] = _summary(report, ("method", "residual_rms_mm", "points", "camera_height_mm"))
    out = args.out or args.camera
    _save(calib, out)
    text = (f"belt ({report['method']}): camera {report['camera_height_mm']:.3f} mm above the belt, normal "
            f"{np.round(plane.normal, 6).tolist()}; residual RMS {report['residual_rms_mm']:.4f} mm over "
            f"{report['points']} points\n  written to {out}")
    emit_report(args, report | {"out": str(out)}, text)
    return 0


def _check(args) -> int:
    from .check import check_file

    findings = check_file(args.file)
    errors = [f for f in findings if f["level"] == "error"]
    report = {"file": args.file, "ok": not errors, "findings": findings}
    text = [f"{args.file}: " + ("usable" if not errors else f"NOT usable ({len(errors)} error(s))")]
    text += [f"  {f['level']:7s} {f['field']}: {f['message']}" for f in findings]
    emit_report(args, report, "\n".join(text))
    return 0 if not errors else 1

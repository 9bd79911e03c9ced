"""`stripeline calibrate colour-rig`: the colour head's rig-to-belt transform into the station's calibration file."""

from __future__ import annotations

import math
import numbers
from pathlib import Path

import cv2
import numpy as np

from stripeline.proto.argtypes import finite_float
from stripeline.proto.cliconv import renamed

from ..calibration import Calibration
from ..files import read_json, writable_file
from .rig import SECTION, ColourRigError, belt_travel_y

SHOTS_HELP = ('JSON file: {"shots": [{"image": "t1.png", "count": N, "laser_centroid_mm": [x, y], '
              '"laser_max_height_mm": h (optional)}, ...]}: the target at two or more places across the belt, each '
              'shot\'s CAPTURE count, and the laser head\'s centroid of that pass (its part message\'s centroid_mm); '
              'image paths relative to this file')
MAX_SHOTS = 64


def add_parser(steps) -> None:
    p = steps.add_parser("colour-rig", help="the colour head's frame tied to the laser head's belt frame",
                         description="Tie the colour head (one camera + projector) to the laser head's belt-fixed "
                                     "map: the belt plane from shots of the bare belt, then the turn and offset "
                                     "(the encoder distance between the heads) from a target part both heads "
                                     "measured. Writes the 'colour_head' section of the calibration file "
                                     "(docs/colour.md).")
    renamed(p, "--calib", "--camera", dest="camera", required=True, metavar="FILE", help="the station's calibration file (laser head, "
                                                                   "belt and motion calibrated)")
    p.add_argument("--procam", required=True, metavar="FILE", help="the colour head's procam calibration "
                                                                   "(OpenCV YAML/JSON or Bouguet .m; 'calibrate procam')")
    p.add_argument("--pattern", metavar="PNG", help="the projected transition pattern (default: the standard one "
                                                    "at the projector's size)")
    p.add_argument("--belt", required=True, nargs="+", metavar="IMAGE", help="shot(s) of the bare belt")
    p.add_argument("--shots", required=True, metavar="FILE", help=SHOTS_HELP)
    p.add_argument("--max-residual", type=finite_float(0, 100, "mm", lo_open=True), default=1.0, metavar="MM",
                   help="refuse a fit whose centroid residual RMS exceeds this (default 1 mm)")
    p.add_argument("--out", metavar="FILE", help="where to write the updated calibration (default: --calib)")
    p.add_argument("--json", action="store_true", help="machine-readable report on standard output")
    p.add_argument("--quiet", action="store_true", help="no progress messages on standard error")
    p.set_defaults(func=run)


def read_rgb(path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ColourRigError(f"{path}: cannot read this image (missing, or not a format OpenCV reads)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _number(value, where: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)) \
            or not lo <= float(value) <= hi:
        raise ColourRigError(f"{where} must be a finite number {lo:g}..{hi:g}, got {value!r}")
    return float(value)


def read_shots(path) -> list:
    """The target shots' file, every field checked (the message names the shot and the field)."""
    from .rig_calibrate import TargetShot

    path = Path(path)
    data = read_json(path, ColourRigError, "colour-rig shots file", SHOTS_HELP)
    if not isinstance(data, dict) or not isinstance(data.get("shots"), list):
        raise ColourRigError(f"{path}: expected {{\"shots\": [...]}}; {SHOTS_HELP}")
    entries = data["shots"]
    if not 2 <= len(entries) <= MAX_SHOTS:
        raise ColourRigError(f"{path}: give 2..{MAX_SHOTS} shots, got {len(entries)}")
    out = []
    for i, e in enumerate(entries):
        where = f"{path}: shot {i + 1}"
        if not isinstance(e, dict):
            raise ColourRigError(f"{where} must be an object with image, count, laser_centroid_mm")
        unknown = sorted(set(e) - {"image", "count", "laser_centroid_mm", "laser_max_height_mm"})
        if unknown:
            raise ColourRigError(f"{where}: unknown field(s) {unknown}")
        if not isinstance(e.get("image"), str) or not e["image"]:
            raise ColourRigError(f"{where}: 'image' must be a file name")
        count = e.get("count")
        if isinstance(count, bool) or not isinstance(count, int) or abs(count) > 2**62:
            raise ColourRigError(f"{where}: 'count' must be a whole encoder count (the CAPTURE event's), got {count!r}")
        c = e.get("laser_centroid_mm")
        if not isinstance(c, list) or len(c) != 2:
            raise ColourRigError(f"{where}: 'laser_centroid_mm' must be [x, y] (mm, the laser head's centroid_mm)")
        xy = tuple(_number(v, f"{where}: 'laser_centroid_mm'", -1e6, 1e9) for v in c)
        hmax = e.get("laser_max_height_mm")
        if hmax is not None:
            hmax = _number(hmax, f"{where}: 'laser_max_height_mm'", 0.0, 1000.0)
        img_path = (path.parent / e["image"])
        out.append(TargetShot(read_rgb(img_path), count, xy, hmax, e["image"]))
    return out


def run(args) -> int:
    from ..calib.report import emit_report, step_progress
    from ..oneshot.procam import ProcamCalibration
    from ..oneshot.single import load_pattern
    from ..oneshot.transitions import TransitionPattern, transition_pattern
    from .rig_calibrate import calibrate_rig

    progress = step_progress(args)
    out = Path(args.out or args.camera)
    writable_file(out, ColourRigError, "calibration file (--out)")
    if not Path(args.camera).exists():
        raise ColourRigError(f"{args.camera}: calibration file not found; calibrate the laser head first "
                             f"(docs/calibration.md)")
    calib = Calibration.load(args.camera, require=("belt_plane", "motion_per_count"))
    procam = ProcamCalibration.load(args.procam)
    pw, ph = procam.projector.size
    pattern = load_pattern(args.pattern) if args.pattern else transition_pattern(proj_width=pw, proj_height=ph)
    if not isinstance(pattern, TransitionPattern):
        raise ColourRigError(f"{args.pattern}: the colour head projects a transition-coded pattern; this is a "
                             f"colour-stripe one")
    if len(args.belt) > MAX_SHOTS:
        raise ColourRigError(f"--belt: give 1..{MAX_SHOTS} shots of the bare belt, got {len(args.belt)}")
    belt = [read_rgb(p) for p in args.belt]
    shots = read_shots(args.shots)
    if progress:
        progress(f"{len(belt)} belt shot(s), {len(shots)} target shots")
    rig, report = calibrate_rig(procam, pattern, belt, shots, belt_travel_y(calib), max_residual_mm=args.max_residual)
    report |= {"out": str(out), "procam": str(args.procam)}
    if not report["ok"]:
        emit_report(args, report, _text(report) + f"\n  NOT written: residual above --max-residual {args.max_residual:g} mm")
        return 1
    data = calib.to_dict()
    data[SECTION] = rig.to_dict()
    new = Calibration.from_dict(data, require=(), source=str(out))  # checked as the daemon will load it
    new.save(out)
    emit_report(args, report, _text(report))
    return 0


def _text(r: dict) -> str:
    lines = [f"colour rig: centroid residual RMS {r['residual_mm']:.3f} mm over {r['shots']} target shots; belt "
             f"plane RMS {r['belt_rms_mm']:.3f} mm over {r['belt_points']} points",
             f"  head camera {r['camera_height_mm']:.1f} mm above the belt, tilted {r['tilt_deg']:.2f} deg, turned "
             f"{r['turn_deg']:.3f} deg; {r['offset_counts']:.1f} counts from the laser line to the head's axis"]
    for s in r["per_shot"]:
        h = (f", height {s['colour_max_height_mm']:.3f} mm (laser {s['laser_max_height_mm']:.3f})"
             if s.get("laser_max_height_mm") is not None else f", height {s['colour_max_height_mm']:.3f} mm")
        lines.append(f"  {s['shot']} (count {s['count']}): residual {s['residual_mm']:.3f} mm{h}, hit rate "
                     f"{s['hit_rate']:.0%}")
    lines.append(f"  written to {r['out']}")
    return "\n".join(lines)

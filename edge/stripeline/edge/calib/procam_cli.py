"""`stripeline calibrate procam`: a projector-camera pair from printed + projected board captures, to the procam format."""

from __future__ import annotations

import re
from pathlib import Path

from stripeline.proto.argtypes import finite_float

from ..errors import CalibrationError
from .board import PROJECTED_HELP, SPEC_HELP, Board

def add_parser(steps) -> None:
    p = steps.add_parser("procam", help="a projector and one camera: printed board + projected board per pose "
                                        "(writes OpenCV YAML or JSON for 'stripeline oneshot CAM --procam')")
    p.add_argument("views", nargs="+", metavar="PRINTED,PROJECTED[,X0:Y0]",
                   help="per pose: the printed board under room light (projector dark), the projector's board on "
                        "the panel's blank part (room light dim), and optionally where this view's board was drawn")
    p.add_argument("--board", required=True, help="the printed board: " + SPEC_HELP + " (chessboard only)")
    p.add_argument("--projected-board", required=True, metavar="SPEC", help=PROJECTED_HELP)
    p.add_argument("--projector", required=True, metavar="WxH", help="projector resolution, e.g. 1024x768")
    p.add_argument("--out", required=True, metavar="FILE", help="procam calibration to write (.yml, .yaml, .xml, .json)")
    p.add_argument("--projector-k2", action="store_true",
                   help="fit the projector's k2 and tangential terms too (only with boards spread over its image)")
    p.add_argument("--max-view-rms", type=finite_float(0, 100, "px", lo_open=True), default=1.0, metavar="PX",
                   help="drop views whose camera reprojection RMS exceeds this and 3x the median (default 1 px)")
    p.add_argument("--json", action="store_true", help="machine-readable report on standard output")
    p.add_argument("--quiet", action="store_true", help="no progress messages on standard error")
    p.set_defaults(func=_procam)


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", text.strip())
    if not m or not (8 <= int(m.group(1)) <= 65536 and 8 <= int(m.group(2)) <= 65536):
        raise CalibrationError(f"--projector must look like 1024x768 (pixels), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def _views(items):
    from .detect import load_image

    views = []
    for item in items:
        parts = item.split(",")
        if len(parts) not in (2, 3):
            raise CalibrationError(f"view {item!r}: expected PRINTED,PROJECTED or PRINTED,PROJECTED,X0:Y0")
        origin = None
        if len(parts) == 3:
            m = re.fullmatch(r"(\d+):(\d+)", parts[2].strip())
            if not m:
                raise CalibrationError(f"view {item!r}: the board origin must be X0:Y0 in projector pixels")
            origin = (int(m.group(1)), int(m.group(2)))
        views.append((Path(parts[0]).name, load_image(parts[0]), load_image(parts[1]), origin))
    return views


def _procam(args) -> int:
    from ..oneshot.procam_calibrate import ProjectedBoard, calibrate_procam
    from .report import emit_report, step_progress

    if not (args.max_view_rms > 0):
        raise CalibrationError(f"--max-view-rms must be > 0 px, got {args.max_view_rms}")
    board = Board.parse(args.board)
    projected = ProjectedBoard.parse(args.projected_board)
    cal, report = calibrate_procam(_views(args.views), board, projected, _size(args.projector),
                                   projector_k1_only=not args.projector_k2, max_view_rms=args.max_view_rms,
                                   progress=step_progress(args))
    out = Path(args.out)
    if out.suffix.lower() not in (".yml", ".yaml", ".xml", ".json"):
        raise CalibrationError(f"--out {out}: write .yml, .yaml, .xml (OpenCV FileStorage) or .json")
    cal.save(out)
    report = report | {"out": str(out), "camera_K": cal.camera.K, "camera_dist": cal.camera.dist,
                       "projector_K": cal.projector.K, "projector_dist": cal.projector.dist, "R": cal.R, "T": cal.T}
    text = [f"procam: camera RMS {report['camera_rms_px']:.4f} px, projector RMS {report['projector_rms_px']:.4f} px, "
            f"stereo RMS {report['stereo_rms_px']:.4f} px from {report['views_used']} views "
            f"({report['views_rejected']} rejected); baseline {report['baseline_mm']:.2f} mm",
            f"  camera fx {cal.camera.K[0, 0]:.2f} fy {cal.camera.K[1, 1]:.2f} cx {cal.camera.K[0, 2]:.2f} "
            f"cy {cal.camera.K[1, 2]:.2f} px",
            f"  projector fx {cal.projector.K[0, 0]:.2f} fy {cal.projector.K[1, 1]:.2f} cx {cal.projector.K[0, 2]:.2f} "
            f"cy {cal.projector.K[1, 2]:.2f} px",
            f"  T {', '.join(f'{v:.2f}' for v in cal.T)} mm (X_projector = R X_camera + T)"]
    text += [f"  {v['name']}: camera {v['camera_rms_px']:.3f} px, projector {v['projector_rms_px']:.3f} px"
             for v in report["per_view"]]
    text += [f"  rejected {r['name']}: {r['reason']}" for r in report["rejected"]]
    text.append(f"  written to {out}")
    emit_report(args, report, "\n".join(text))
    return 0

"""Calibration figures: accuracy against ground truth on rendered sessions, the real sets, and pattern modelling
(paper 002's grid search against the least-squares solver: speed, marker MSE, effect on calibration).

Everything on one core (cv2.setNumThreads(1)); times are wall-clock medians of repeated runs.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from stripeline.edge.calib.board import Board
from stripeline.edge.calib.camera import calibrate_camera
from stripeline.edge.calib.detect import Detection, detect, load_and_detect
from stripeline.edge.calib.laser_plane import calibrate_laser_plane
from stripeline.edge.calib.motion import calibrate_motion
from stripeline.edge.calib.belt import belt_from_plate
from stripeline.edge.calib.pattern_model import model_points, paper_grid_search, paper_pattern_model
from stripeline.sim.calib_render import camera_poses, pose, station_camera, write_station_set

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def timed(fn, repeat=1):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, float(np.median(times))


def plane_err(plane, truth):
    n, d = plane.normal, plane.d
    nt, dt = np.asarray(truth["normal"]), truth["d"]
    if n @ nt < 0:
        n, d = -n, -d
    working = np.array([0.0, 0.0, dt / nt[2]])
    return math.degrees(math.acos(min(1.0, float(n @ nt)))), float(n @ working - d)


def station(seed: int) -> None:
    board_spec = "chessboard:9x6:25"
    board = Board.parse(board_spec)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        truth, t_render = timed(lambda: write_station_set(root, board_spec, seed=seed))
        files = truth["files"]
        views = files["camera"] + [off for _, off in files["laser"]] + files["motion"] + files["belt"]
        dets, t_det = timed(lambda: load_and_detect([root / f for f in views], board))
        result, t_cal = timed(lambda: calibrate_camera(dets))
        cal = result.calibration
        k, kt = cal.camera_matrix, np.asarray(truth["camera"]["camera_matrix"])
        print(f"station seed {seed}: rendered {len(views) + 7} images in {t_render:.1f} s; detection "
              f"{t_det / len(views) * 1000:.0f} ms/view; calibration {t_cal * 1000:.0f} ms ({len(views)} views)")
        print(f"  camera: RMS {result.rms_px:.4f} px; fx err {100 * (k[0, 0] / kt[0, 0] - 1):+.4f} %, fy err "
              f"{100 * (k[1, 1] / kt[1, 1] - 1):+.4f} %, principal point off by "
              f"{math.hypot(k[0, 2] - kt[0, 2], k[1, 2] - kt[1, 2]):.2f} px")
        for label, pairs in (("laser-off pairs", [(root / a, root / b) for a, b in files["laser"]]),
                             ("laser found directly", [(root / a, None) for a, _ in files["laser"]])):
            (plane, rep), t = timed(lambda: calibrate_laser_plane(pairs, board, cal))
            ang, off = plane_err(plane, truth["laser_plane"])
            print(f"  laser plane ({label}): angle err {ang:.4f} deg, offset at the working point {off:+.4f} mm, "
                  f"residual RMS {rep['residual_rms_mm']:.4f} mm, {rep['points']} points, {t / len(pairs) * 1000:.0f} ms/view")
        (plane, rep), _ = timed(lambda: calibrate_laser_plane([(root / a, root / b) for a, b in files["laser"]], board,
                                                              cal, pattern_model=True))
        ang, off = plane_err(plane, truth["laser_plane"])
        pm_cam = calibrate_camera(dets, pattern_model=True).calibration.camera_matrix
        print(f"  with --pattern-model: laser plane angle err {ang:.4f} deg, offset {off:+.4f} mm; camera fx err "
              f"{100 * (pm_cam[0, 0] / kt[0, 0] - 1):+.4f} %")
        (motion, rep), _ = timed(lambda: calibrate_motion([root / f for f in files["motion"]], truth["counts"], board, cal))
        mt = np.asarray(truth["motion_per_count"])
        print(f"  motion: {np.linalg.norm(motion) * 1000:.4f} um/count (truth {np.linalg.norm(mt) * 1000:.4f}), err "
              f"{100 * (np.linalg.norm(motion) / np.linalg.norm(mt) - 1):+.4f} %, reported sigma "
              f"{100 * rep['relative_sigma']:.4f} %")
        (belt, rep), _ = timed(lambda: belt_from_plate([root / f for f in files["belt"]], board, cal,
                                                       thickness_mm=truth["thickness_mm"]))
        ang, off = plane_err(belt, truth["belt_plane"])
        print(f"  belt: angle err {ang:.4f} deg, offset {off:+.4f} mm")


def division(seed: int) -> None:
    from stripeline.sim.calib_render import CalibRenderer

    board = Board.parse("chessboard:9x6:25")
    cam = station_camera("division")
    renderer = CalibRenderer(cam, board)
    rng = np.random.default_rng(seed)
    dets = [detect(renderer.render(r, t, rng=rng).image, board, str(i))
            for i, (r, t) in enumerate(camera_poses(board, cam, count=16, seed=seed))]
    result, t = timed(lambda: calibrate_camera(dets, "division"))
    c = result.calibration
    print(f"division model (16 rendered views): kappa {c.division_kappa:.5f} (truth {cam.division_kappa}), fx err "
          f"{100 * (c.camera_matrix[0, 0] / cam.camera_matrix[0, 0] - 1):+.4f} %, RMS {result.rms_px:.4f} px, "
          f"fit {t:.2f} s")


def real_sets() -> None:
    left = sorted((SHARED / "opencv_stereo_chessboard").glob("left*.jpg"))
    board = Board.parse("chessboard:9x6:25")
    dets = load_and_detect(left, board)
    for model in ("brown", "division"):
        r, t = timed(lambda: calibrate_camera(dets, model, fix_aspect=True))
        k = r.calibration.camera_matrix
        extra = f", kappa {r.calibration.division_kappa:.4f}" if model == "division" else ""
        print(f"opencv_stereo_chessboard ({model}, fix aspect): RMS {r.rms_px:.4f} px (ref 0.3926), f {k[0, 0]:.3f} "
              f"(ref 535.916), c ({k[0, 2]:.2f}, {k[1, 2]:.2f}) (ref 342.28, 235.57){extra}; {t * 1000:.0f} ms")
    r = calibrate_camera(dets, fix_aspect=True, pattern_model=True)
    print(f"  with --pattern-model: RMS {r.rms_px:.4f} px, f {r.calibration.camera_matrix[0, 0]:.3f}")
    imgs = sorted((SHARED / "opencv_charuco_5x7").glob("img_*.jpg"))
    board = Board.parse("charuco:5x7:40:20:DICT_6X6_250")
    dets = load_and_detect(imgs, board)
    r = calibrate_camera(dets)
    print(f"opencv_charuco_5x7: corners per view {[len(d.image_points) for d in dets]}, RMS {r.rms_px:.4f} px "
          f"(ref 0.1824), fx {r.calibration.camera_matrix[0, 0]:.1f} (ref 452.5, ill-conditioned)")


def pattern_modelling(seed: int) -> None:
    board = Board.parse("chessboard:9x6:25")
    cam = station_camera()
    cam.dist_coeffs[:] = 0
    design = board.object_points()
    print("pattern modelling on synthetic markers (9x6 board at 500 mm, ideal pinhole, Gaussian noise):")
    print("  view            sigma  MSE captured-vs-truth  paper: model-vs-captured init -> centre search "
          "| vs truth   LS: model-vs-captured | vs truth")
    rng = np.random.default_rng(seed)
    speed = []
    for angles in ((10, 5, 0), (25, -20, 10)):
        rot, t = pose(*angles, (0, 0, 500), centre_on=board)
        true = cam.project(design @ rot.T + t)
        for sigma in (1.2, 1.6):
            noisy = true + rng.normal(0, sigma, true.shape)
            paper, t_paper = timed(lambda: paper_pattern_model(design[:, :2], noisy))
            _, t_grid = timed(lambda: paper_grid_search(design[:, :2], noisy, np.array([0, 0, -4.0])), repeat=3)
            ls, t_ls = timed(lambda: model_points(design[:, :2], noisy), repeat=200)
            speed.append((t_grid, t_paper, t_ls))

            def fmt(v):
                return f"{v[0]:.2f}/{v[1]:.2f}"

            mse = lambda a, b: np.mean((a - b) ** 2, axis=0)  # noqa: E731
            print(f"  {str(angles):15s} {sigma:4.1f}   {fmt(mse(noisy, true)):20s}  {fmt(paper.mse_initial)} -> "
                  f"{fmt(paper.mse)} | {fmt(mse(paper.points, true))}      {fmt(mse(ls, noisy))} | {fmt(mse(ls, true))}")
    grid, full, ls = np.median(np.array(speed), axis=0)
    print(f"  speed: paper grid search over a,b,c (10^6 planes) {grid:.2f} s, whole paper method (with centre search) "
          f"{full:.2f} s; least squares {ls * 1e6:.0f} us => {grid / ls:.0f}x faster than the grid search, "
          f"{full / ls:.0f}x than the whole method")

    # Effect on calibration against ground truth: corners with noise, raw against pattern-modelled.
    cam = station_camera()
    poses = camera_poses(board, cam, count=12, seed=2)
    errs = []
    for s in range(10):
        r = np.random.default_rng(100 + s)
        dets = []
        for i, (rot, t) in enumerate(poses):
            d = Detection(str(i), cam.image_size)
            d.image_points = cam.project(design @ rot.T + t) + r.normal(0, 0.5, (len(design), 2))
            d.object_points, d.ids = design, np.arange(len(design))
            dets.append(d)
        raw = calibrate_camera(dets).calibration.camera_matrix
        pm = calibrate_camera(dets, pattern_model=True).calibration.camera_matrix
        errs.append([raw[0, 0] - cam.camera_matrix[0, 0], pm[0, 0] - cam.camera_matrix[0, 0],
                     math.hypot(raw[0, 2] - cam.camera_matrix[0, 2], raw[1, 2] - cam.camera_matrix[1, 2]),
                     math.hypot(pm[0, 2] - cam.camera_matrix[0, 2], pm[1, 2] - cam.camera_matrix[1, 2])])
    e = np.sqrt(np.mean(np.square(errs), axis=0))
    print(f"  calibration vs truth (12 views, corner noise 0.5 px, 10 trials, RMS): fx err raw {e[0]:.3f} px, "
          f"pattern-modelled {e[1]:.3f} px; principal point raw {e[2]:.3f} px, pattern-modelled {e[3]:.3f} px")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="skip the rendered station session")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    pattern_modelling(args.seed)
    real_sets()
    division(args.seed)
    if not args.quick:
        station(args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())

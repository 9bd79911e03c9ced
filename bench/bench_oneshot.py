"""Benchmark of one-shot reconstruction: speed of a 1024x768 stereo pair on one core, accuracy, calibration."""

import os
import tempfile
import time

import cv2
import numpy as np

from stripeline.edge.oneshot.calibrate import _projector_from, calibrate, load_captures
from stripeline.edge.oneshot.colours import LEVELS, ColourError, ColourStats, merge_stats, sample_points, select_colours
from stripeline.edge.oneshot.model import Rig, nominal_rig
from stripeline.edge.oneshot.pattern import debruijn_pattern, paper_pattern
from stripeline.edge.oneshot.reconstruct import Reconstructor
from stripeline.sim.oneshot_eval import evaluate
from stripeline.sim.oneshot_render import (Plane, Scene, demo_scene, projector_depth, render,
                                           render_colour_trials, render_dot_captures)

cv2.setNumThreads(1)  # one core, as the target says


def colour_table(rig):
    levels = LEVELS  # the paper's 11 levels per component: 1,331 colours
    scene = Scene([Plane((0, 0, 0), (0, 0, 1), (0.85, 0.85, 0.85))], noise=1.5, supersample=1)
    cols = [(r, g, b) for r in levels for g in levels for b in levels]
    stats = []
    t0 = time.perf_counter()
    for cam in ("cam1", "cam2"):
        for rgb, img in render_colour_trials(rig, cols, scene, cam):
            try:
                stats.append(ColourStats.from_samples(rgb, sample_points(img)))
            except ColourError:
                pass
    table = select_colours(merge_stats(stats), count=6)
    print(f"colour trials: {len(cols)} colours x 2 cameras, selection of 6 in {time.perf_counter() - t0:.1f} s:")
    for e in table.entries:
        print(f"  {e.name:9s} rgb {str(e.rgb):16s} hue {e.hue[0] % 1:.3f}..{e.hue[2] % 1:.3f} "
              f"(mean {e.hue[1]:.3f})  S {e.sat[1]:.2f}  V {e.val[1]:.2f}")
    return table


def speed_and_accuracy(rig, name, pattern, repeats=20):
    scene = demo_scene()
    img = pattern.to_image()
    dm = projector_depth(rig, scene)
    c1, c2 = render(rig, scene, img, "cam1", dm), render(rig, scene, img, "cam2", dm)
    rec = Reconstructor(rig, pattern)
    rec.run(c1.image, c2.image)  # warm-up
    times, cpu, stages = [], [], []
    for _ in range(repeats):
        t0, p0 = time.perf_counter(), time.process_time()
        cloud = rec.run(c1.image, c2.image)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - p0)  # CPU time: what one core spends, even on a busy machine
        stages.append(cloud.report["time_s"])
    ev = evaluate(cloud, c1, scene, rig.cam1, pattern)
    med = float(np.median(times))
    st = {k: np.median([s[k] for s in stages]) * 1000 for k in ("decode", "match", "triangulate")}
    r = cloud.report
    cmed = float(np.median(cpu))
    print(f"{name}: 1024x768 pair, one core: CPU {cmed * 1000:.1f} ms median = {1 / cmed:.1f} "
          f"reconstructions/s (best {1 / min(cpu):.1f}/s); wall {med * 1000:.1f} ms median = {1 / med:.1f}/s "
          f"(decode {st['decode']:.1f}, match {st['match']:.1f}, triangulate {st['triangulate']:.1f} ms wall)")
    print(f"  {r['points']} points; stripes seen {r['stripes_seen']}, matched {r['stripes_matched']} "
          f"({r['matched_by_code']} by code), conflicts removed {r['conflicts_removed']}")
    print(f"  vs ground truth: {ev['matched_correctly']}/{ev['visible_stripes']} visible stripes right "
          f"({100 * ev['share_correct']:.1f} %), {ev['matched_wrongly']} wrong; point RMS {ev['rms_mm']:.3f} mm, "
          f"p99 {ev['p99_abs_mm']:.3f} mm, max {ev['max_abs_mm']:.2f} mm")
    return c1, c2, scene


def one_camera(rig, pattern, c1, scene):
    cloud = Reconstructor(rig, pattern).run(c1.image, np.zeros_like(c1.image))
    ev = evaluate(cloud, c1, scene, rig.cam1, pattern)
    print(f"De Bruijn, camera II covered: {ev['matched_correctly']}/{ev['visible_stripes']} right "
          f"({100 * ev['share_correct']:.1f} %), {ev['matched_wrongly']} wrong, RMS {ev['rms_mm']:.3f} mm")


def calibration(rig):
    truth = Rig(_projector_from(rig.projector, [930.0, 0.300, 0.012, -0.00012, 0.000004, 26.1]),
                rig.cam1.with_params(rig.cam1.params + [12, -8, 6, 0.004, -0.010, 0.006, 0.0001, 0.000005, 0.15]),
                rig.cam2.with_params(rig.cam2.params + [-9, 7, -5, -0.005, 0.008, -0.004, -0.0002, 4e-6, -0.1]))
    with tempfile.TemporaryDirectory() as d:
        render_dot_captures(truth, d, np.arange(16) * 10.0, noise=2.0)
        t0 = time.perf_counter()
        obs = load_captures(os.path.join(d, "manifest.json"))
        t1 = time.perf_counter()
        cal = calibrate(rig, obs)
        t2 = time.perf_counter()
    r = cal.report
    dev = np.abs(cal.params - truth.params)
    names = list(r["parameters"])
    sig = np.array([r["parameters"][n]["sigma"] for n in names])
    worst = max((dev[i] / sig[i], names[i]) for i in range(27) if sig[i] > 0)
    print(f"calibration, 1024x768, {r['dots']} dots in {r['views']} views: mean E1 {r['E1_mean_mm']:.3f}, "
          f"E2 {r['E2_mean_mm']:.3f}, E3 {r['E3_mean_mm']:.3f} mm (paper: 0.199, 0.172, 0.177); "
          f"dots found in {t1 - t0:.1f} s, fit {t2 - t1:.1f} s")
    pos = [i for i, n in enumerate(names) if n[0] in "xyz"]
    ang = [i for i, n in enumerate(names) if n.split("_")[0] in ("psi", "phi", "theta")]
    foc = [i for i, n in enumerate(names) if n.startswith("f_")]
    print(f"  vs truth: positions within {dev[pos].max():.3f} mm, angles within {dev[ang].max() * 1000:.3f} mrad, "
          f"focal lengths within {dev[foc].max() * 1000:.1f} um; worst {worst[0]:.1f} sigma ({worst[1]})")


def procam_one_camera():
    """One camera + projector with an OpenCV-style calibration: transition- and colour-coded patterns."""
    from stripeline.edge.oneshot.procam import from_fields
    from stripeline.edge.oneshot.single import SingleReconstructor, table_from_colours
    from stripeline.edge.oneshot.transitions import transition_pattern
    from stripeline.sim.procam_render import (Box, HandField, Plane as PPlane, ProcamScene, Sphere, default_rig,
                                              flat, render as prender, score, visible_crossings)

    rig = default_rig()
    cal = from_fields(rig, "truth")
    scenes = {
        "plane": [PPlane((0, 0, 650), (0.1, -0.15, -1), (0.8, 0.8, 0.8))],
        "sphere": [PPlane((0, 0, 720), (0, 0, -1), (0.8, 0.8, 0.8)), Sphere((0, 0, 600), 70, (0.8, 0.8, 0.78))],
        "demo": [PPlane((0, 0, 720), (0.05, -0.1, -1), (0.8, 0.8, 0.8)), Sphere((-100, 40, 610), 60, (0.8, 0.8, 0.78)),
                 Box((115, 60, 620), (80, 70, 60), (0.2, -0.5, 0.1), (0.75, 0.78, 0.8)),
                 HandField(z0=660, centre=(10, -95), scale=0.7)],
    }
    six = [(255, 255, 255), (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 0, 255), (255, 255, 0)]
    tp = transition_pattern()
    cp = debruijn_pattern(table_from_colours(six), n=3)
    print(f"one camera + procam calibration, camera {rig['cam_size'][0]}x{rig['cam_size'][1]}, projector 1024x768, "
          f"baseline {np.linalg.norm(rig['T']):.0f} mm, scene at 540-800 mm:")
    for label, pat, feats, tol in (("transition-coded B(5,3)", tp, tp.edges - 0.5, 2.0),
                                   ("colour De Bruijn B(6,3)", cp, cp.centres - 0.5, 4.0)):
        rec = SingleReconstructor(cal, pat)
        for name, objs in scenes.items():
            cap = prender(rig, ProcamScene(objs), pat.to_image())
            times = []
            for _ in range(5):
                c0 = time.process_time()
                cloud = rec.run(cap.image)
                times.append(time.process_time() - c0)
            col = (pat.edges if hasattr(pat, "edges") else pat.centres)[cloud.feature] - 0.5
            sc = score(cap, cloud.pixel, col, cloud.points, tol_px=tol)
            vis = visible_crossings(cap, feats)
            c0 = time.process_time()
            for _ in range(5):
                cv2.GaussianBlur(cap.image, (5, 5), 0)
            base = (time.process_time() - c0) / 5
            print(f"  {label:24s} {name:6s}: decoded right {sc['right_mask'].sum()}/{vis} visible "
                  f"({100 * sc['right_mask'].sum() / max(vis, 1):.1f} %), wrong {sc['wrong']}; point RMS "
                  f"{sc['rms_mm']:.3f} mm (p99 {sc['p99_mm']:.2f}); CPU {1000 * np.median(times):.0f} ms/frame "
                  f"(best {1000 * min(times):.0f}; baseline 5x5 blur of the frame {1000 * base:.1f} ms)")
    # Dark and coloured surfaces, ambient 0.12, camera gamma 2.2, projector gamma 2.6.
    objs = scenes["demo"][:3]
    for ob, alb in zip(objs, ((0.22, 0.2, 0.2), (0.9, 0.3, 0.25), (0.15, 0.35, 0.8))):
        ob.albedo = alb
    sc_ = ProcamScene(objs, ambient=(0.12, 0.12, 0.12), camera_gamma=2.2, projector_gamma=2.6, seed=5)
    cap = prender(rig, sc_, tp.to_image())
    white = prender(rig, sc_, flat(rig, 255), with_truth=False, supersample=1).image
    off = prender(rig, sc_, flat(rig, 0), with_truth=False, supersample=1).image
    vis = visible_crossings(cap, tp.edges - 0.5)
    rec = SingleReconstructor(cal, tp, camera_gamma=2.2)
    for how, args in (("white+off frames", (white, off)), ("local normalisation", ())):
        cloud = rec.run(cap.image, *args)
        sc = score(cap, cloud.pixel, tp.edges[cloud.feature] - 0.5, cloud.points)
        print(f"  transitions, dark/coloured + ambient + gammas, {how:19s}: decoded right "
              f"{100 * sc['right_mask'].sum() / vis:.1f} %, wrong {sc['wrong']}, RMS {sc['rms_mm']:.3f} mm")


def procam_calibration():
    """`calibrate procam` on 9 rendered poses at 480x360 against the renderer's rig."""
    from stripeline.edge.calib.board import Board
    from stripeline.edge.oneshot.procam_calibrate import ProjectedBoard, calibrate_procam
    from stripeline.sim.procam_render import (PROJECTED_BOARD as PB, calibration_poses, chessboard_image,
                                              default_rig, render_panels)

    rig = default_rig((480, 360))
    poses = calibration_poses(rig, count=9)
    imgs = [chessboard_image(PB["cols"], PB["rows"], PB["square"], o, rig["proj_size"]) for _, o in poses]
    views = [(f"pose{i}", cv2.cvtColor(a, cv2.COLOR_RGB2BGR), cv2.cvtColor(b, cv2.COLOR_RGB2BGR), poses[i][1])
             for i, (a, b) in enumerate(render_panels(rig, [p for p, _ in poses], imgs))]
    c0 = time.process_time()
    cal, rep = calibrate_procam(views, Board.parse("chessboard:8x6:20"),
                                ProjectedBoard(PB["cols"], PB["rows"], PB["square"], (0, 0)), rig["proj_size"])
    cpu = time.process_time() - c0
    Kc, Kp = np.asarray(rig["cam_K"]), np.asarray(rig["proj_K"])
    dR = np.degrees(np.linalg.norm(cv2.Rodrigues(cal.R @ np.asarray(rig["R"]).T)[0]))
    print(f"calibrate procam, 480x360, {rep['views_used']} of 9 poses used ({rep['views_rejected']} rejected: "
          f"{'; '.join(r['reason'][:40] for r in rep['rejected'])}), CPU {cpu:.1f} s:")
    print(f"  RMS camera {rep['camera_rms_px']:.3f} px, projector {rep['projector_rms_px']:.3f} px, stereo "
          f"{rep['stereo_rms_px']:.3f} px")
    print(f"  vs truth: camera f {100 * np.abs(np.diag(cal.camera.K)[:2] / np.diag(Kc)[:2] - 1).max():.2f} %, "
          f"c {np.abs(cal.camera.K[:2, 2] - Kc[:2, 2]).max():.1f} px; projector f "
          f"{100 * np.abs(np.diag(cal.projector.K)[:2] / np.diag(Kp)[:2] - 1).max():.2f} %, c "
          f"{np.abs(cal.projector.K[:2, 2] - Kp[:2, 2]).max():.1f} px; R {dR:.3f} deg; T "
          f"{np.linalg.norm(cal.T - rig['T']):.2f} mm of {np.linalg.norm(rig['T']):.0f} mm")


def main():
    if os.environ.get("ONESHOT_BENCH_ONLY") == "procam":
        procam_one_camera()
        procam_calibration()
        return
    rig = nominal_rig()
    table = colour_table(rig)
    speed_and_accuracy(rig, "paper pattern (66 stripes, 6 colours)", paper_pattern(table))
    db = debruijn_pattern(table, n=3)
    c1, _, scene = speed_and_accuracy(rig, f"De Bruijn B(6,3) pattern ({len(db)} stripes)", db)
    one_camera(rig, db, c1, scene)
    procam_one_camera()
    procam_calibration()
    if os.environ.get("ONESHOT_BENCH_CALIB", "1") != "0":
        calibration(rig)


if __name__ == "__main__":
    main()

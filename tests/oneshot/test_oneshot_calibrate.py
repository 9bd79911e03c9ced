"""The 27-parameter calibration on rendered dot captures (paper 000, section 3.3), and the chain it feeds."""

import json

import numpy as np
import pytest

from stripeline.edge.oneshot.calibrate import (CalibrationFitError, _projector_from, angles_of, calibrate,
                                               detect_dots, errors, load_captures, opencv_guess, order_grid)
from stripeline.edge.oneshot.model import rotation
from stripeline.edge.oneshot.model import Rig
from stripeline.edge.oneshot.reconstruct import Reconstructor
from stripeline.sim.oneshot_eval import evaluate
from stripeline.sim.oneshot_render import Plane, Scene, Sphere, projector_depth, render, render_dot_captures


def _truth(nominal: Rig) -> Rig:
    """A rig that is not the nominal one: every device moved by millimetres and turned by milliradians."""
    proj = _projector_from(nominal.projector, [930.0, 0.300, 0.012, -0.00012, 0.000004, 26.1])
    c1 = nominal.cam1.with_params(nominal.cam1.params + [12, -8, 6, 0.004, -0.010, 0.006, 0.0001, 0.000005, 0.15])
    c2 = nominal.cam2.with_params(nominal.cam2.params + [-9, 7, -5, -0.005, 0.008, -0.004, -0.0002, 0.000004, -0.1])
    return Rig(proj, c1, c2)


@pytest.fixture(scope="module")
def captures(tmp_path_factory, rig):
    """The paper's procedure at 512 x 384: a 9 x 9 dot grid, the panel at 16 heights, both cameras."""
    truth = _truth(rig)
    out = tmp_path_factory.mktemp("dots")
    render_dot_captures(truth.with_camera_size(512, 384), out, np.arange(16) * 10.0, noise=2.0, seed=3)
    return truth, out / "manifest.json"


@pytest.fixture(scope="module")
def fitted(captures, rig):
    truth, manifest = captures
    obs = load_captures(manifest)
    return truth, obs, calibrate(rig, obs)


def test_calibration_reaches_the_papers_error_and_the_truth(fitted, rig):
    truth, obs, cal = fitted
    r = cal.report
    assert r["dots"] == 1296 and r["views"] == 16  # the paper's 9 x 9 x 16 points
    for k in ("E1_mean_mm", "E2_mean_mm", "E3_mean_mm"):
        assert r[k] <= 0.2, r[k]
    # Starting from the nominal rig, the errors were far larger: the fit did the work.
    assert min(e.mean() for e in errors(rig.with_camera_size(512, 384), obs)) > 2.0
    # Parameters close to truth, in absolute terms and within their own reported uncertainty.
    tol = {"x": 1.5, "y": 1.5, "z": 1.5, "psi": 5e-4, "phi": 5e-4, "theta": 5e-4, "f": 0.05}
    for (name, est), true in zip(r["parameters"].items(), truth.params):
        base = name.split("_")[0]
        if base in tol:
            assert abs(est["value"] - true) <= tol[base], (name, est, true)
        if est["sigma"] > 0:
            assert abs(est["value"] - true) <= 5 * est["sigma"] + 1e-9, (name, est, true)
    assert abs(r["parameters"]["k1_c2"]["value"] - truth.cam2.k1) < 0.1 * abs(truth.cam2.k1)


def test_calibrated_rig_reconstructs_a_scene(fitted, paper_pat):
    """The chain: rendered with the true rig, reconstructed with the calibrated one."""
    truth, _, cal = fitted
    small_truth, small_cal = truth.with_camera_size(512, 384), cal.with_camera_size(512, 384)
    scene = Scene([Plane((0, 0, 0), (0, 0, 1), (0.8, 0.8, 0.8)), Sphere((20, -10, 40), 50, (0.85, 0.8, 0.8))], seed=2)
    img = paper_pat.to_image()
    dm = projector_depth(small_truth, scene)
    c1, c2 = (render(small_truth, scene, img, c, dm) for c in ("cam1", "cam2"))
    cloud = Reconstructor(small_cal, paper_pat).run(c1.image, c2.image)
    ev = evaluate(cloud, c1, scene, small_truth.cam1, paper_pat)
    assert ev["matched_wrongly"] == 0 and ev["share_correct"] >= 0.95 and ev["rms_mm"] <= 0.3, ev


def test_rig_file_keeps_the_report(fitted, tmp_path):
    _, _, cal = fitted
    cal.save(tmp_path / "rig.json")
    d = json.loads((tmp_path / "rig.json").read_text())
    assert d["report"]["E1_mean_mm"] == cal.report["E1_mean_mm"] and len(d["report"]["parameters"]) == 27
    assert np.allclose(Rig.load(tmp_path / "rig.json").params, cal.params)


def test_dot_grid_problems_are_reported(captures):
    _, manifest = captures
    import cv2

    img = cv2.imread(str(manifest.parent / "cam1_z00.png"))
    pts = detect_dots(img)
    assert len(pts) == 81
    grid = order_grid(pts, 9, 9, "x")
    assert np.all(np.diff(grid.reshape(9, 9, 2)[:, :, 0], axis=1) > 0)  # left to right in every row
    with pytest.raises(CalibrationFitError, match="found 80 dots"):
        order_grid(pts[1:], 9, 9, "view 0 cam1")
    man = json.loads(manifest.read_text())
    man["views"] = man["views"][:2]
    bad = manifest.parent / "two.json"
    bad.write_text(json.dumps(man))
    with pytest.raises(CalibrationFitError, match="three or more heights"):
        load_captures(bad)


def test_a_hopeless_initial_guess_is_refused(fitted, rig):
    _, obs, _ = fitted
    far = rig.with_params(rig.params + np.r_[np.zeros(9), [0, 0, 0, 0, 3.0, 0, 0, 0, 0], np.zeros(9)])  # faces away
    with pytest.raises(CalibrationFitError, match="too far"):
        calibrate(far, obs)


def test_opencv_initial_guess_from_a_rough_description(fitted, rig):
    truth, obs, cal = fitted
    # Cameras described 40-60 mm and 0.05-0.08 rad off, focal lengths 1.2-1.5 mm off.
    rough = rig.with_params(rig.params + np.r_[np.zeros(9), [60, -40, 50, 0.05, -0.08, 0.05, 0, 0, 1.5],
                                               [-50, 40, -40, -0.06, 0.07, -0.05, 0, 0, -1.2]])
    assert np.mean([e.mean() for e in errors(rough.with_camera_size(512, 384), obs)]) > 50
    guess = opencv_guess(rough.with_camera_size(512, 384), obs)
    assert np.mean([e.mean() for e in errors(guess, obs)]) < 2.0  # OpenCV lands close to the answer
    assert np.abs(guess.cam1.centre - truth.cam1.centre).max() < 30
    fit = calibrate(rough, obs, init="opencv")
    assert fit.report["E1_mean_mm"] <= 0.2 and np.allclose(fit.params, cal.params, atol=0.05)


def test_angles_of_inverts_eq_6():
    for a in ([0.1, -0.7, 0.3], [-0.4, 1.2, -2.0], [0.0, 0.0, 0.0]):
        assert np.allclose(angles_of(rotation(*a)), a)

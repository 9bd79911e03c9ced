"""End to end on a rendered calibration session with ground truth: camera, laser plane, motion, belt, check."""

import json
import math

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.proto.cli import main

BOARD = "chessboard:9x6:25"


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """The rendered session, and a calibration file built from it by the five commands in turn."""
    root = tmp_path_factory.mktemp("station")
    # Through the CLI, as a user would try it: `stripeline calibrate render DIR`.
    assert main(["calibrate", "render", str(root), "--board", BOARD, "--seed", "3", "--quiet"]) == 0
    truth = json.loads((root / "truth.json").read_text())
    assert truth["board"] == BOARD and len(truth["files"]["camera"]) == 20
    return root, truth


def plane_errors(plane, truth_plane):
    """(angle deg, mm): angle between the planes, and their distance where the optical axis meets the true one."""
    n, d = np.asarray(plane["normal"]), plane["d"]
    nt, dt = np.asarray(truth_plane["normal"]), truth_plane["d"]
    if n @ nt < 0:
        n, d = -n, -d
    angle = math.degrees(math.acos(min(1.0, float(n @ nt))))
    working_point = np.array([0.0, 0.0, dt / nt[2]])
    return angle, abs(float(n @ working_point - d))


@pytest.fixture(scope="module")
def calibrated(session, tmp_path_factory):
    root, truth = session
    files = truth["files"]
    out = tmp_path_factory.mktemp("out") / "calibration.json"
    # Every view of the plate is a camera view too, as a user would use them.
    views = files["camera"] + [off for _, off in files["laser"]] + files["motion"] + files["belt"]
    reports = {}
    capsys = _Capture()
    code, reports["camera"] = capsys.run(["calibrate", "camera", *[str(root / f) for f in views], "--board", BOARD,
                                          "--out", str(out)])
    assert code == 0
    pairs = [f"{root / on},{root / off}" for on, off in files["laser"]]
    code, reports["laser"] = capsys.run(["calibrate", "laser-plane", *pairs, "--board", BOARD, "--camera", str(out)])
    assert code == 0
    counts = [str(c) for c in truth["counts"]]
    code, reports["motion"] = capsys.run(["calibrate", "motion", *[str(root / f) for f in files["motion"]],
                                          "--counts", *counts, "--board", BOARD, "--camera", str(out)])
    assert code == 0
    code, reports["belt"] = capsys.run(["calibrate", "belt", *[str(root / f) for f in files["belt"]], "--board", BOARD,
                                        "--thickness", str(truth["thickness_mm"]), "--camera", str(out)])
    assert code == 0
    return out, reports


class _Capture:
    """Runs the CLI in-process and parses its --json standard output (module-scoped fixtures cannot use capsys)."""

    def run(self, argv):
        import contextlib
        import io

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = main(argv + ["--json", "--quiet"])
        text = buf.getvalue()
        return code, (json.loads(text) if text.strip() else None)


def test_camera_focal_length_against_truth(session, calibrated):
    _, truth = session
    out, reports = calibrated
    cam = reports["camera"]
    assert {"rms_px", "views_used", "views_rejected"} <= set(cam)
    assert cam["views_used"] == 28 and cam["views_rejected"] == 0
    assert cam["rms_px"] < 0.1
    k_true = np.asarray(truth["camera"]["camera_matrix"])
    k = np.asarray(Calibration.load(out, require=()).camera_matrix)
    assert abs(k[0, 0] / k_true[0, 0] - 1) < 0.005
    assert abs(k[1, 1] / k_true[1, 1] - 1) < 0.005
    assert np.hypot(k[0, 2] - k_true[0, 2], k[1, 2] - k_true[1, 2]) < 2.0


def test_laser_plane_against_truth(session, calibrated):
    _, truth = session
    out, reports = calibrated
    rep = reports["laser"]
    assert rep["points"] > 800 and rep["residual_rms_mm"] < 0.15
    angle, offset = plane_errors(json.loads(out.read_text())["laser_plane"], truth["laser_plane"])
    assert angle < 0.1
    assert offset < 0.1


def test_motion_per_count_against_truth(session, calibrated):
    _, truth = session
    out, reports = calibrated
    motion = np.asarray(json.loads(out.read_text())["motion_per_count"])
    m_true = np.asarray(truth["motion_per_count"])
    rel = abs(np.linalg.norm(motion) / np.linalg.norm(m_true) - 1)
    assert rel < 0.005
    direction = math.degrees(math.acos(motion @ m_true / np.linalg.norm(motion) / np.linalg.norm(m_true)))
    assert direction < 0.5
    # The reported uncertainty is honest: the true error is within a few sigma of it (and sigma is small).
    rep = reports["motion"]
    assert rep["relative_sigma"] < 0.005
    assert abs(np.linalg.norm(motion) - np.linalg.norm(m_true)) < 5 * rep["mm_per_count_sigma"] + 1e-5


def test_belt_plane_against_truth_and_check_passes(session, calibrated):
    _, truth = session
    out, reports = calibrated
    angle, offset = plane_errors(json.loads(out.read_text())["belt_plane"], truth["belt_plane"])
    assert angle < 0.1 and offset < 0.2
    assert reports["belt"]["camera_height_mm"] == pytest.approx(-truth["belt_plane"]["d"], abs=0.5)
    # The finished file is complete and every plausibility check passes.
    calib = Calibration.load(out)
    assert set(calib.quality) >= {"camera", "laser_plane", "motion", "belt"}
    code, rep = _Capture().run(["calibrate", "check", str(out)])
    assert code == 0 and rep["ok"]
    assert not [f for f in rep["findings"] if f["level"] != "ok"]


def test_belt_from_laser_on_bare_belt(session, calibrated, tmp_path):
    root, truth = session
    out, _ = calibrated
    copy = tmp_path / "c.json"
    copy.write_text(out.read_text())
    code, rep = _Capture().run(["calibrate", "belt", str(root / truth["files"]["belt_laser"]), "--laser",
                                "--camera", str(copy)])
    assert code == 0 and rep["method"] == "laser"
    angle, offset = plane_errors(json.loads(copy.read_text())["belt_plane"], truth["belt_plane"])
    # One line and the motion direction: coarser than the plate, still well under a degree.
    assert angle < 0.3 and offset < 0.3


def test_laser_plane_found_directly_without_laser_off_images(session, calibrated, tmp_path):
    root, truth = session
    out, _ = calibrated
    copy = tmp_path / "c.json"
    copy.write_text(out.read_text())
    ons = [str(root / on) for on, _ in truth["files"]["laser"]]
    code, rep = _Capture().run(["calibrate", "laser-plane", *ons, "--board", BOARD, "--camera", str(copy)])
    assert code == 0 and rep["views_used"] == 4
    angle, offset = plane_errors(json.loads(copy.read_text())["laser_plane"], truth["laser_plane"])
    assert angle < 0.1 and offset < 0.15


def test_laser_plane_with_pattern_model(session, calibrated, tmp_path):
    root, truth = session
    out, _ = calibrated
    copy = tmp_path / "c.json"
    copy.write_text(out.read_text())
    pairs = [f"{root / on},{root / off}" for on, off in truth["files"]["laser"]]
    code, rep = _Capture().run(["calibrate", "laser-plane", *pairs, "--board", BOARD, "--camera", str(copy),
                                "--pattern-model"])
    assert code == 0
    angle, offset = plane_errors(json.loads(copy.read_text())["laser_plane"], truth["laser_plane"])
    assert angle < 0.1 and offset < 0.1


def test_laser_plane_refusals_say_why(session, calibrated, tmp_path, capsys):
    root, truth = session
    out, _ = calibrated
    copy = tmp_path / "c.json"
    copy.write_text(out.read_text())
    before = copy.read_text()
    on, off = truth["files"]["laser"][0]
    # One pose gives one line: no plane.
    code = main(["calibrate", "laser-plane", f"{root / on},{root / off}", "--board", BOARD, "--camera", str(copy),
                 "--quiet"])
    assert code == 1 and "2 or more poses" in capsys.readouterr().err
    # A threshold below what the data can do is refused with the figure, and the file is left alone.
    pairs = [f"{root / a},{root / b}" for a, b in truth["files"]["laser"]]
    code = main(["calibrate", "laser-plane", *pairs, "--board", BOARD, "--camera", str(copy), "--max-rms", "0.001",
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and "RMS (limit 0.001 mm)" in err
    assert copy.read_text() == before


def test_check_names_what_is_wrong(tmp_path, capsys):
    good = {"image_size": [640, 480], "camera_matrix": [[820, 0, 320], [0, 820, 240], [0, 0, 1]],
            "dist_coeffs": [0, 0, 0, 0, 0], "laser_plane": {"normal": [0, 0.866, -0.5], "d": -250},
            "belt_plane": {"normal": [0, 0, -1], "d": -560}, "motion_per_count": [0, 0.05, 0]}
    path = tmp_path / "c.json"
    path.write_text(json.dumps({k: v for k, v in good.items() if k != "laser_plane"}))
    assert main(["calibrate", "check", str(path)]) == 1
    assert "laser_plane: missing" in capsys.readouterr().out
    # Motion towards the camera, and a focal length that makes no sense for the image.
    path.write_text(json.dumps(good | {"motion_per_count": [0.0, 0.0, 0.05],
                                       "camera_matrix": [[20, 0, 320], [0, 20, 240], [0, 0, 1]]}))
    code, rep = _Capture().run(["calibrate", "check", str(path)])
    assert code == 1
    errors = {f["field"] for f in rep["findings"] if f["level"] == "error"}
    assert errors == {"camera_matrix", "motion_per_count"} or "file" in errors
    path.write_text(json.dumps(good))
    code, rep = _Capture().run(["calibrate", "check", str(path)])
    assert code == 0 and rep["ok"]

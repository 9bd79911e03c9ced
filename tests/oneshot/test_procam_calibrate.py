"""`stripeline calibrate procam` on rendered poses: it recovers the renderer's camera, projector and R, T."""

import json

import cv2
import numpy as np
import pytest

from stripeline.edge.oneshot.procam import ProcamCalibration
from stripeline.edge.oneshot.procam_calibrate import ProcamCalibrationError, ProjectedBoard
from stripeline.proto.cli import main
from stripeline.sim.procam_render import PROJECTED_BOARD, calibration_poses, chessboard_image, default_rig, render_panels


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """Nine poses at 480x360; the projected board moves over the projector image from pose to pose."""
    d = tmp_path_factory.mktemp("procam_cal")
    rig = default_rig((480, 360))
    poses = calibration_poses(rig, count=9)
    B = PROJECTED_BOARD
    imgs = [chessboard_image(B["cols"], B["rows"], B["square"], origin, rig["proj_size"]) for _, origin in poses]
    views = []
    for i, (printed, projected) in enumerate(render_panels(rig, [p for p, _ in poses], imgs)):
        a, b = d / f"printed_{i}.png", d / f"projected_{i}.png"
        cv2.imwrite(str(a), cv2.cvtColor(printed, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(b), cv2.cvtColor(projected, cv2.COLOR_RGB2BGR))
        views.append(f"{a},{b},{poses[i][1][0]}:{poses[i][1][1]}")
    return d, rig, views


def test_recovers_the_rendered_rig(session, capsys):
    d, rig, views = session
    out = d / "procam.yml"
    code = main(["calibrate", "procam", *views, "--board", "chessboard:8x6:20", "--projected-board",
                 f"{PROJECTED_BOARD['cols']}x{PROJECTED_BOARD['rows']}:{PROJECTED_BOARD['square']}",
                 "--projector", "1024x768", "--out", str(out), "--json", "--quiet"])
    rep = json.loads(capsys.readouterr().out)
    assert code == 0
    assert rep["views_used"] >= 5 and rep["views_used"] + rep["views_rejected"] == 9
    assert all(r["reason"] for r in rep["rejected"])  # every rejected view says why
    assert rep["camera_rms_px"] < 0.3 and rep["projector_rms_px"] < 0.3 and rep["stereo_rms_px"] < 0.3
    assert len(rep["per_view"]) == rep["views_used"]
    cal = ProcamCalibration.load(out)
    Kc, Kp = np.asarray(rig["cam_K"]), np.asarray(rig["proj_K"])
    assert np.allclose(np.diag(cal.camera.K)[:2], np.diag(Kc)[:2], rtol=0.02)
    assert np.allclose(cal.camera.K[:2, 2], Kc[:2, 2], atol=8)
    assert np.allclose(np.diag(cal.projector.K)[:2], np.diag(Kp)[:2], rtol=0.02)
    assert np.allclose(cal.projector.K[:2, 2], Kp[:2, 2], atol=25)
    dR = np.degrees(np.linalg.norm(cv2.Rodrigues(cal.R @ np.asarray(rig["R"]).T)[0]))
    assert dR < 0.4
    assert np.linalg.norm(cal.T - rig["T"]) < 0.025 * np.linalg.norm(rig["T"])
    assert cal.camera.size == (480, 360) and cal.projector.size == (1024, 768)


def test_bad_specs_and_too_few_views(session, capsys):
    d, rig, views = session
    with pytest.raises(ProcamCalibrationError, match="COLSxROWS"):
        ProjectedBoard.parse("6x4")
    code = main(["calibrate", "procam", *views[:2], "--board", "chessboard:8x6:20", "--projected-board", "6x4:40",
                 "--projector", "1024x768", "--out", str(d / "x.yml"), "--quiet"])
    err = capsys.readouterr().err
    assert code != 0 and "usable views" in err and "Traceback" not in err
    code = main(["calibrate", "procam", views[0].rsplit(",", 1)[0] + ",12", "--board", "chessboard:8x6:20",
                 "--projected-board", "6x4:40", "--projector", "1024x768", "--out", str(d / "x.yml"), "--quiet"])
    err = capsys.readouterr().err
    assert code != 0 and "X0:Y0" in err
    code = main(["calibrate", "procam", *views, "--board", "chessboard:8x6:20", "--projected-board", "6x4:40",
                 "--projector", "1024", "--out", str(d / "x.yml"), "--quiet"])
    assert code != 0 and "--projector" in capsys.readouterr().err

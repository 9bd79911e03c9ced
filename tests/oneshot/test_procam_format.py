"""Procam calibration files: OpenCV FileStorage YAML/JSON, plain JSON and Bouguet .m read alike; bad ones refused by field."""

import json

import cv2
import numpy as np
import pytest

from stripeline.edge.oneshot.procam import ProcamCalibration, ProcamError

K1 = [[1400.5, 0.0, 640.2], [0.0, 1401.5, 479.8], [0.0, 0.0, 1.0]]
D1 = [-0.12, 0.09, 0.001, -0.0005, 0.01]
K2 = [[2100.0, 0.0, 512.0], [0.0, 2102.0, 700.0], [0.0, 0.0, 1.0]]
D2 = [0.03, -0.04, 0.0, 0.0, 0.0]
OM = [0.02, -0.31, 0.01]
T = [195.0, -3.5, 42.0]

YAML = f"""%YAML:1.0
---
cam_K: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ {", ".join(str(v) for r in K1 for v in r)} ]
cam_kc: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ {", ".join(map(str, D1))} ]
proj_K: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ {", ".join(str(v) for r in K2 for v in r)} ]
proj_kc: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ {", ".join(map(str, D2))} ]
R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ {", ".join(str(v) for v in cv2.Rodrigues(np.array(OM))[0].ravel())} ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ {", ".join(map(str, T))} ]
cam_width: 1280
cam_height: 960
proj_width: 1024
proj_height: 768
"""

# As Bouguet's toolbox writes Calib_Results_stereo.m (camera = left, projector = right), by hand.
BOUGUET = f"""% Intrinsic and Extrinsic Camera Parameters
%
% This script file can be directly executed under Matlab to recover the camera intrinsic and extrinsic parameters.

%-- Focal length:
fc_left = [ 1400.5 ; 1401.5 ];
%-- Principal point:
cc_left = [ 640.2 ; 479.8 ];
%-- Skew coefficient:
alpha_c_left = 0.000000000000000;
%-- Distortion coefficients:
kc_left = [ {" ; ".join(map(str, D1))} ];
nx_left = 1280;
ny_left = 960;
fc_right = [ 2100.0 ; 2102.0 ];
cc_right = [ 512.0 ; 700.0 ];
alpha_c_right = 0.0;
kc_right = [ {" ; ".join(map(str, D2))} ];
nx_right = 1024;
ny_right = 768;
%-- Rotation vector:
om = [ {" ; ".join(map(str, OM))} ];
%-- Translation vector:
T = [ {" ; ".join(map(str, T))} ];
R = rodrigues(om);
"""


def _plain(**over):
    d = {"cam_K": K1, "cam_dist": D1, "cam_size": [1280, 960], "proj_K": K2, "proj_dist": D2,
         "proj_size": [1024, 768], "om": OM, "T": T}
    d.update(over)
    return {k: v for k, v in d.items() if v is not None}


def _check(cal):
    assert np.allclose(cal.camera.K, K1) and np.allclose(cal.projector.K, K2)
    assert np.allclose(cal.camera.dist, D1) and np.allclose(cal.projector.dist, D2)
    assert cal.camera.size == (1280, 960) and cal.projector.size == (1024, 768)
    assert np.allclose(cv2.Rodrigues(cal.R)[0].ravel(), OM, atol=1e-9)
    assert np.allclose(cal.T, T)
    # The projector's centre in camera coordinates, from X_p = R X_c + T.
    assert np.allclose(cal.R @ cal.projector_centre + cal.T, 0, atol=1e-9)


def test_hand_written_files_of_every_kind_agree(tmp_path):
    (tmp_path / "cal.yml").write_text(YAML)
    (tmp_path / "cal.m").write_text(BOUGUET)
    (tmp_path / "cal.json").write_text(json.dumps(_plain()))
    for name in ("cal.yml", "cal.m", "cal.json"):
        _check(ProcamCalibration.load(tmp_path / name))


def test_round_trip_through_opencv_yaml_and_json(tmp_path):
    (tmp_path / "cal.json").write_text(json.dumps(_plain()))
    cal = ProcamCalibration.load(tmp_path / "cal.json")
    for name in ("out.yml", "out.json", "out.xml"):
        cal.save(tmp_path / name)
        _check(ProcamCalibration.load(tmp_path / name))
    # cv2.FileStorage's own JSON (opencv-matrix objects) reads too.
    fs = cv2.FileStorage(str(tmp_path / "cv.json"), cv2.FILE_STORAGE_WRITE)
    for k, v in (("M1", np.array(K1)), ("D1", np.array(D1)), ("M2", np.array(K2)), ("D2", np.array(D2)),
                 ("R", cal.R), ("T", np.array(T).reshape(3, 1))):
        fs.write(k, v)
    for k, v in (("cam_width", 1280), ("cam_height", 960), ("proj_width", 1024), ("proj_height", 768)):
        fs.write(k, v)
    fs.release()
    _check(ProcamCalibration.load(tmp_path / "cv.json"))


def test_bouguet_skew_becomes_k01(tmp_path):
    (tmp_path / "s.m").write_text(BOUGUET.replace("alpha_c_left = 0.000000000000000;", "alpha_c_left = 0.002;"))
    cal = ProcamCalibration.load(tmp_path / "s.m")
    assert cal.camera.K[0, 1] == pytest.approx(0.002 * 1400.5)


@pytest.mark.parametrize("over, field", [
    ({"cam_K": None}, "cam_K"),
    ({"cam_K": [[1, 2], [3, 4]]}, "cam_K"),
    ({"cam_K": [[-5, 0, 1], [0, 5, 1], [0, 0, 1]]}, "cam_K"),
    ({"proj_dist": [0.1, 0.2, 0.3]}, "proj_dist"),
    ({"proj_dist": [0.1, "x", 0, 0, 0]}, "proj_dist"),
    ({"cam_size": None}, "cam_size"),
    ({"proj_size": [1024.5, 768]}, "proj_size"),
    ({"proj_size": [100, 100]}, "proj_K"),  # principal point far outside the image
    ({"om": None}, "'R' (3x3) or 'om'"),
    ({"om": None, "R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}, "'R'"),
    ({"T": [0.1, 0, 0]}, "'T'"),
    ({"T": None}, "'T'"),
    ({"T": [float("nan"), 0, 0]}, "'T'"),
    ({"format": "something/2"}, "'format'"),
])
def test_bad_json_names_the_field(tmp_path, over, field):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(_plain(**over)))
    with pytest.raises(ProcamError, match=field.replace("(", r"\(").replace(")", r"\)")):
        ProcamCalibration.load(f)


@pytest.mark.parametrize("edit, field", [
    (("fc_right = [ 2100.0 ; 2102.0 ];", ""), "fc_right"),
    (("kc_left = [", "kc_left = [ 1 ; 2 ; 3 ; 4 ; 5 ; 6 ; "), "kc_left"),
    (("nx_right = 1024;", ""), "nx_right"),
    (("om = [", "om = [ 9 ; "), "om"),
    (("cc_left = [ 640.2 ; 479.8 ];", "cc_left = [ 640.2 ];"), "cc_left"),
])
def test_bad_bouguet_names_the_field(tmp_path, edit, field):
    f = tmp_path / "bad.m"
    f.write_text(BOUGUET.replace(*edit))
    with pytest.raises(ProcamError, match=field):
        ProcamCalibration.load(f)


def test_unreadable_files(tmp_path):
    with pytest.raises(ProcamError, match="not found"):
        ProcamCalibration.load(tmp_path / "none.yml")
    (tmp_path / "a.json").write_text("{not json")
    with pytest.raises(ProcamError, match="not valid JSON"):
        ProcamCalibration.load(tmp_path / "a.json")
    (tmp_path / "a.yml").write_text("%YAML:1.0\n---\ncam_K: [1, 2\n")
    with pytest.raises(ProcamError, match="a.yml"):
        ProcamCalibration.load(tmp_path / "a.yml")
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(ProcamError, match="unknown kind"):
        ProcamCalibration.load(tmp_path / "a.txt")

"""The calibration file and the scan recording: validation that names what is wrong, and geometry round trips."""

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration, intersect_plane
from stripeline.edge.errors import CalibrationError, RecordingError
from stripeline.edge.recording import Recording, RecordingWriter


def good_calibration() -> dict:
    return {
        "image_size": [752, 480],
        "camera_matrix": [[1200.0, 0, 376.0], [0, 1200.0, 240.0], [0, 0, 1]],
        "dist_coeffs": [-0.2, 0.05, 0.001, -0.0005, 0.0],
        "laser_plane": {"normal": [0.0, 0.866, -0.5], "d": -150.0},
        "belt_plane": {"normal": [0.0, 0.0, -1.0], "d": -300.0},
        "motion_per_count": [0.0, 0.05, 0.0],
    }


@pytest.mark.parametrize("field", ["camera_matrix", "laser_plane", "belt_plane", "motion_per_count", "image_size"])
def test_missing_field_is_named(field):
    data = good_calibration()
    del data[field]
    with pytest.raises(CalibrationError, match=field):
        Calibration.from_dict(data)


def test_belt_normal_pointing_away_is_refused():
    data = good_calibration()
    data["belt_plane"] = {"normal": [0, 0, 1.0], "d": 300.0}
    with pytest.raises(CalibrationError, match="belt_plane"):
        Calibration.from_dict(data)


@pytest.mark.parametrize("model", ["brown", "division"])
def test_distort_undistort_round_trip(model):
    data = good_calibration()
    if model == "division":
        data.update(distortion_model="division", division_kappa=-0.3)
    calib = Calibration.from_dict(data)
    u, v = np.meshgrid(np.linspace(0, 751, 20), np.linspace(0, 479, 15))
    pixels = np.column_stack([u.ravel(), v.ravel()])
    back = calib.distort(calib.undistort(pixels))
    assert np.max(np.abs(back - pixels)) < 1e-3


def test_laser_point_lies_on_plane_and_height_is_above_belt():
    calib = Calibration.from_dict(good_calibration())
    points = intersect_plane(calib.rays(np.array([[376.0, 240.0], [100.0, 300.0]])), calib.laser_plane)
    assert np.allclose(calib.laser_plane.signed_distance(points), 0, atol=1e-9)
    rotation, origin = calib.belt_frame()
    assert np.allclose(rotation @ rotation.T, np.eye(3))
    assert np.isclose(np.linalg.det(rotation), 1.0)
    heights = (points - origin) @ rotation[2]
    assert np.allclose(heights, calib.belt_plane.signed_distance(points))


def test_save_load_round_trip(tmp_path):
    calib = Calibration.from_dict(good_calibration() | {"quality": {"rms_px": 0.2}, "note": "kept"})
    calib.save(tmp_path / "c.json")
    again = Calibration.load(tmp_path / "c.json")
    assert np.allclose(again.camera_matrix, calib.camera_matrix)
    assert again.quality == {"rms_px": 0.2} and again.extras == {"note": "kept"}


def test_recording_round_trip_and_errors(tmp_path):
    frame = (np.arange(48 * 64) % 256).astype(np.uint8).reshape(48, 64)
    with RecordingWriter(tmp_path / "rec", calibration=good_calibration()) as writer:
        writer.write(frame, 0, 10)
        writer.write(frame[::-1], 12345, 15)
    rec = Recording(tmp_path / "rec")
    assert [r.encoder for r in rec.records] == [10, 15]
    assert np.array_equal(rec.load_frame(1), frame[::-1])

    (tmp_path / "rec" / "frames.csv").write_text("index,t_us,encoder\n0,0,10\n1,100,9\n")
    with pytest.raises(RecordingError, match="row 3.*backwards"):
        Recording(tmp_path / "rec")
    (tmp_path / "rec" / "frames.csv").write_text("index,t_us,encoder\n0,0,10\n1,x,12\n")
    with pytest.raises(RecordingError, match="row 3"):
        Recording(tmp_path / "rec")
    (tmp_path / "rec" / "frames.csv").write_text("index,t_us,encoder\n0,0,10\n7,100,12\n")
    with pytest.raises(RecordingError, match="000007.png"):
        Recording(tmp_path / "rec").load_frame(1)

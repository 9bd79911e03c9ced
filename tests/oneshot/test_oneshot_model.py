"""The device model of paper 000 section 3.1: projection and back-projection, distortion, rotation order, rig files."""

import json
import math

import numpy as np
import pytest

from stripeline.edge.oneshot.model import Device, Rig, RigError, nominal_rig, rotation


def _devices(rig):
    return [("projector", rig.projector), ("cam1", rig.cam1), ("cam2", rig.cam2)]


@pytest.mark.parametrize("name", ["projector", "cam1", "cam2"])
def test_projection_inverts_back_projection(rig, name):
    dev = dict(_devices(rig))[name]
    rng = np.random.default_rng(3)
    nx = rng.uniform(0, dev.h_pixels, 500)
    ny = rng.uniform(0, dev.v_pixels, 500)
    d = dev.rays(nx, ny)
    t = rng.uniform(400, 1600, 500)
    pts = dev.centre + t[:, None] * d
    px, py = dev.project(pts)
    assert np.abs(px - nx).max() < 1e-6 and np.abs(py - ny).max() < 1e-6
    # And the points are in front of the device (negative device z).
    assert np.all(dev.to_device(pts)[:, 2] < 0)


def test_distortion_series_is_inverted_exactly(rig):
    dev = rig.cam2  # the strongest lens of the paper's rig
    xd = np.linspace(-3.2, 3.2, 101)
    yd = np.linspace(-2.4, 2.4, 101)
    XD, YD = np.meshgrid(xd, yd)
    xu, yu = dev.undistort(XD, YD)
    assert np.abs(xu - XD).max() > 0.01  # there is distortion to undo
    back = dev.distort(xu, yu)
    assert np.abs(back[0] - XD).max() < 1e-10 and np.abs(back[1] - YD).max() < 1e-10


def test_rotation_order_is_rz_rx_ry():
    psi, phi, theta = 0.3, -0.7, 0.2
    c, s = math.cos, math.sin
    rz = np.array([[c(theta), -s(theta), 0], [s(theta), c(theta), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, c(psi), -s(psi)], [0, s(psi), c(psi)]])
    ry = np.array([[c(phi), 0, s(phi)], [0, 1, 0], [-s(phi), 0, c(phi)]])
    R = rotation(psi, phi, theta)
    assert np.allclose(R, rz @ rx @ ry)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert not np.allclose(R, ry @ rx @ rz)  # the order matters


def test_pixel_to_sensor_follows_eq_1_2():
    dev = Device(0, 0, 100, 0, 0, 0, 0, 0, 10, 1024, 768, 6.4, 4.8)
    xd, yd = dev.pixel_to_sensor(np.array([0.0, 512.0, 1024.0]), np.array([0.0, 384.0, 768.0]))
    assert np.allclose(xd, [-3.2, 0, 3.2]) and np.allclose(yd, [2.4, 0, -2.4])  # y up, origin centre
    # Eq. (7): the ray runs from the sensor point through the centre, so an unrotated device looks down
    # (-z) and its picture is inverted: a pixel right of centre sees -x, one above centre sees -y.
    d = dev.rays(np.array([612.0, 512.0]), np.array([384.0, 284.0]))
    assert np.all(d[:, 2] < 0)
    assert d[0, 0] < 0 and abs(d[0, 1]) < 1e-12 and d[1, 1] < 0 and abs(d[1, 0]) < 1e-12


def test_nominal_projector_centre_ray_meets_the_origin(rig):
    p = rig.projector
    d = p.rays(np.array([512.0]), np.array([384.0]))[0]
    t = -p.z / d[2]
    assert np.allclose(p.centre + t * d, 0, atol=1e-9)


def test_27_parameters_round_trip_through_json(tmp_path, rig):
    assert rig.params.shape == (27,)
    moved = rig.with_params(rig.params + np.linspace(0, 0.01, 27))
    f = tmp_path / "rig.json"
    moved.save(f)
    back = Rig.load(f)
    assert np.allclose(back.params, moved.params, rtol=0, atol=1e-12)
    assert back.cam1.h_pixels == 1024 and back.projector.width_mm == 14.0


def test_bad_rig_files_say_what_is_wrong(tmp_path):
    f = tmp_path / "rig.json"
    with pytest.raises(RigError, match="not found"):
        Rig.load(f)
    d = nominal_rig().to_dict()
    del d["cam2"]["k1"]
    f.write_text(json.dumps(d))
    with pytest.raises(RigError, match=r"cam2: missing parameter\(s\) k1"):
        Rig.load(f)
    d = nominal_rig().to_dict()
    d["projector"]["f"] = -3
    f.write_text(json.dumps(d))
    with pytest.raises(RigError, match="focal length"):
        Rig.load(f)
    f.write_text("{not json")
    with pytest.raises(RigError, match="not a readable JSON"):
        Rig.load(f)

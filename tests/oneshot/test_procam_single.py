"""One camera with a procam calibration: transition- and colour-coded patterns on renders with ground truth.

The renderer (stripeline.sim.procam_render) casts rays through OpenCV's lens model and meets each surface
explicitly; the decoder and the column-plane triangulation under test share none of it.
"""

import json

import cv2
import numpy as np
import pytest

from stripeline.edge.oneshot.pattern import debruijn_pattern
from stripeline.edge.oneshot.ply import read_ply
from stripeline.edge.oneshot.procam import from_fields
from stripeline.edge.oneshot.single import ColumnPlanes, SingleError, SingleReconstructor, load_pattern, table_from_colours
from stripeline.edge.oneshot.transitions import read_transition_image, transition_pattern
from stripeline.proto.cli import main
from stripeline.sim.procam_render import (Box, HandField, Plane, ProcamScene, Sphere, default_rig, flat, project,
                                          render, score, visible_crossings)

SIX = [(255, 255, 255), (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 0, 255), (255, 255, 0)]
FLOOR, SPHERE, BOX, HAND = 0, 1, 2, 3


def _objects(colourful=False):
    objs = [Plane((0, 0, 720), (0.05, -0.1, -1), (0.8, 0.8, 0.8)), Sphere((-100, 40, 610), 60, (0.8, 0.8, 0.78)),
            Box((115, 60, 620), (80, 70, 60), (0.2, -0.5, 0.1), (0.75, 0.78, 0.8)),
            HandField(z0=660, centre=(10, -95), scale=0.7)]
    if colourful:  # dark floor, red ball, blue box, skin
        for ob, alb in zip(objs, ((0.22, 0.2, 0.2), (0.9, 0.3, 0.25), (0.15, 0.35, 0.8), (0.7, 0.45, 0.35))):
            ob.albedo = alb
    return objs


@pytest.fixture(scope="module")
def rig():
    return default_rig()


@pytest.fixture(scope="module")
def cal(rig):
    return from_fields(rig, "truth")


@pytest.fixture(scope="module")
def tpat():
    return transition_pattern()


@pytest.fixture(scope="module")
def trans_run(rig, cal, tpat):
    cap = render(rig, ProcamScene(_objects()), tpat.to_image())
    cloud = SingleReconstructor(cal, tpat).run(cap.image)
    return cap, cloud, score(cap, cloud.pixel, tpat.edges[cloud.feature] - 0.5, cloud.points)


def _fit_plane(p):
    c = p.mean(axis=0)
    n = np.linalg.svd(p - c, full_matrices=False)[2][2]
    return np.sqrt(np.mean(((p - c) @ n) ** 2))


def _fit_sphere(p):
    A = np.column_stack([2 * p, np.ones(len(p))])
    b = (p ** 2).sum(axis=1)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    return x[:3], np.sqrt(x[3] + x[:3] @ x[:3])


def test_column_planes_meet_rendered_points_exactly(rig, cal):
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-200, 200, 500), rng.uniform(-150, 150, 500), rng.uniform(450, 900, 500)])
    xy = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), rig["cam_K"], rig["cam_dist"])[0].reshape(-1, 2)
    u = project(rig, pts)[:, 0]
    got, res = ColumnPlanes(cal).triangulate(xy, u)
    assert np.abs(got - pts).max() < 1e-4 and res.max() < 1e-6


def test_transition_edges_decoded_in_order_with_no_wrong_ones(trans_run, tpat):
    cap, cloud, s = trans_run
    visible = visible_crossings(cap, tpat.edges - 0.5)
    assert s["right_mask"].sum() >= 0.92 * visible  # share of the visible edges decoded right
    assert s["wrong"] <= 2e-3 * s["decoded"]
    assert cloud.report["decoded_share"] > 0.9 and cloud.report["points"] == len(cloud.points)
    # Along each row of the floor, the decoded projector edges run left to right with the camera's x.
    on = s["object"] == FLOOR
    row, x, j = cloud.pixel[on, 1], cloud.pixel[on, 0], cloud.feature[on]
    order = np.lexsort((x, row))
    same = np.diff(row[order]) == 0
    steps = np.diff(j[order])[same]
    assert np.mean(steps > 0) > 0.998
    assert set(np.unique(steps[steps > 0])[:3]) <= {1, 2, 3}  # neighbours, or one or two missed


def test_transition_geometry_plane_sphere_hand(trans_run):
    cap, cloud, s = trans_run
    assert s["rms_mm"] < 0.25 and s["p99_mm"] < 1.0
    ok = s["right_mask"]
    floor = cloud.points[ok & (s["object"] == FLOOR)]
    assert len(floor) > 10000 and _fit_plane(floor) < 0.2
    ball = cloud.points[ok & (s["object"] == SPHERE)]
    centre, radius = _fit_sphere(ball)
    assert len(ball) > 2000 and abs(radius - 60) < 0.2 and np.linalg.norm(centre - [-100, 40, 610]) < 0.4
    hand = ok & (s["object"] == HAND)
    assert hand.sum() > 2000
    # The hand's points against the rendered surface at the same pixels (the score's truth).
    err = np.linalg.norm(cloud.points[hand] - _truth_points(cap, cloud.pixel[hand]), axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.3


def _truth_points(cap, xy):
    from stripeline.sim.procam_render import truth_at
    return truth_at(cap, xy)[1]


def test_colour_debruijn_from_its_image(tmp_path, rig, cal):
    pat = debruijn_pattern(table_from_colours(SIX), n=3)
    cv2.imwrite(str(tmp_path / "p.png"), cv2.cvtColor(pat.to_image(), cv2.COLOR_RGB2BGR))
    read = load_pattern(tmp_path / "p.png")  # no colour table given: its colours from the image
    assert read.window == 3 and np.array_equal(read.x0, pat.x0)
    cap = render(rig, ProcamScene(_objects()[:3]), read.to_image())
    cloud = SingleReconstructor(cal, read).run(cap.image)
    s = score(cap, cloud.pixel, read.centres[cloud.feature] - 0.5, cloud.points, tol_px=4.0)
    visible = visible_crossings(cap, read.centres - 0.5)
    assert s["right_mask"].sum() >= 0.9 * visible
    assert s["wrong"] <= 5e-3 * s["decoded"]
    assert s["rms_mm"] < 0.6


@pytest.fixture(scope="module")
def hard_scene(rig, tpat):
    """Dark and coloured surfaces, strong ambient light, camera gamma 2.2 and projector gamma 2.6."""
    sc = ProcamScene(_objects(colourful=True)[:3], ambient=(0.12, 0.12, 0.12), camera_gamma=2.2,
                     projector_gamma=2.6, seed=5)
    cap = render(rig, sc, tpat.to_image())
    white = render(rig, sc, flat(rig, 255), with_truth=False, supersample=1).image
    off = render(rig, sc, flat(rig, 0), with_truth=False, supersample=1).image
    return cap, white, off


@pytest.mark.parametrize("frames", ["white+off", "local"])
def test_transitions_on_coloured_dark_surfaces_under_ambient(hard_scene, cal, tpat, frames):
    cap, white, off = hard_scene
    rec = SingleReconstructor(cal, tpat, camera_gamma=2.2)
    cloud = rec.run(cap.image, white, off) if frames == "white+off" else rec.run(cap.image)
    s = score(cap, cloud.pixel, tpat.edges[cloud.feature] - 0.5, cloud.points)
    visible = visible_crossings(cap, tpat.edges - 0.5)
    assert s["right_mask"].sum() >= (0.9 if frames == "white+off" else 0.8) * visible
    assert s["wrong"] <= 3e-3 * s["decoded"]
    assert s["rms_mm"] < 0.35
    for obj in (FLOOR, SPHERE, BOX):  # every surface, dark or coloured, gives points
        assert np.count_nonzero(s["right_mask"] & (s["object"] == obj)) > 1000


def test_transition_pattern_read_back_from_its_image(tpat):
    back = read_transition_image(tpat.to_image())
    assert np.array_equal(back.bits, tpat.bits) and back.x0 == tpat.x0 and back.window == tpat.window
    bad = tpat.to_image().copy()
    bad[:100, 300:310] = 128
    with pytest.raises(Exception, match="rows"):
        read_transition_image(bad)


def test_refuses_wrong_sizes_and_repeating_patterns(cal, tpat):
    rec = SingleReconstructor(cal, tpat)
    with pytest.raises(SingleError, match="640x480"):
        rec.run(np.zeros((100, 100, 3), np.uint8))
    small = transition_pattern(proj_width=800, proj_height=600)
    with pytest.raises(SingleError, match="1024x768"):
        SingleReconstructor(cal, small)


def test_cli_one_camera(tmp_path, capsys, rig, cal, tpat, trans_run):
    cap = trans_run[0]
    cv2.imwrite(str(tmp_path / "pattern.png"), cv2.cvtColor(tpat.to_image(), cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "cam.png"), cv2.cvtColor(cap.image, cv2.COLOR_RGB2BGR))
    cal.save(tmp_path / "procam.yml")
    code = main(["oneshot", str(tmp_path / "cam.png"), "--procam", str(tmp_path / "procam.yml"), "--pattern",
                 str(tmp_path / "pattern.png"), "--out", str(tmp_path / "cloud.ply"), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert code == 0 and rep["pattern"] == "transitions" and rep["decoded_share"] > 0.9
    ply = read_ply(tmp_path / "cloud.ply")
    assert len(ply) == rep["points"] > 30000
    assert np.mean((ply["z"] > 450) & (ply["z"] < 850)) > 0.999  # the scene lies 540..810 mm deep
    code = main(["oneshot", str(tmp_path / "cam.png"), "--procam", str(tmp_path / "none.yml"), "--pattern",
                 str(tmp_path / "pattern.png"), "--out", str(tmp_path / "c2.ply")])
    err = capsys.readouterr().err
    assert code != 0 and "none.yml" in err and "Traceback" not in err


def test_render_procam_command_then_colour_decode(tmp_path, capsys):
    d = tmp_path / "r"
    assert main(["oneshot", "render-procam", "--out", str(d), "--kind", "colour", "--scene", "plane",
                 "--size", "480x360"]) == 0
    capsys.readouterr()
    code = main(["oneshot", str(d / "cam.png"), "--procam", str(d / "procam.yml"), "--pattern", str(d / "pattern.png"),
                 "--out", str(d / "cloud.ply"), "--white", str(d / "white.png"), "--off", str(d / "off.png"), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert code == 0 and rep["pattern"] == "image" and rep["albedo"] == "white/off frames"
    ply = read_ply(d / "cloud.ply")
    truth = np.load(d / "truth.npz")
    z = truth["points"][..., 2]
    assert len(ply) > 10000 and np.nanmin(z) - 1 < np.median(ply["z"]) < np.nanmax(z) + 1
    pts = np.column_stack([ply["x"], ply["y"], ply["z"]]).astype(float)
    assert _fit_plane(pts) < 0.3  # one tilted plane: flat, no outliers

"""Reconstruction of rendered scenes against ground truth: stripes matched correctly, point error, De Bruijn, one camera."""

import numpy as np
import pytest

from stripeline.edge.oneshot.reconstruct import ReconstructionError, Reconstructor
from stripeline.sim.oneshot_render import demo_scene
from stripeline.sim.oneshot_eval import evaluate
from stripeline.sim.oneshot_render import Plane, Scene, projector_depth, render


def _pair(rig, scene, pattern):
    img = pattern.to_image()
    dm = projector_depth(rig, scene)
    return render(rig, scene, img, "cam1", dm), render(rig, scene, img, "cam2", dm)


def _plane_objects(cloud, scene, cam1, obj=0):
    """Which matched segments of camera I lie on object `obj` (by the pixel ray's true first hit)."""
    st = cloud.segments
    seg_obj = np.full(len(st.seg_len), -1)
    runs = np.flatnonzero(st.segment >= 0)
    _, _, idx = scene.intersect(cam1.centre, cam1.rays(st.x[runs], st.y[runs]))
    for s in range(len(st.seg_len)):
        o = idx[st.segment[runs] == s]
        seg_obj[s] = np.bincount(o[o >= 0]).argmax() if np.any(o >= 0) else -1
    return seg_obj == obj


@pytest.fixture(scope="module")
def full_demo(rig, paper_pat):
    """The real-size case the targets are defined at: 1024 x 768, the paper's 66-stripe pattern."""
    scene = demo_scene()
    c1, c2 = _pair(rig, scene, paper_pat)
    rec = Reconstructor(rig, paper_pat)
    return scene, c1, c2, rec.run(c1.image, c2.image)


def test_full_size_scene_meets_the_targets(rig, paper_pat, full_demo):
    scene, c1, c2, cloud = full_demo
    ev = evaluate(cloud, c1, scene, rig.cam1, paper_pat)
    assert ev["visible_stripes"] > 120
    assert ev["share_correct"] >= 0.95, ev
    assert ev["rms_mm"] <= 0.3, ev
    assert ev["points"] > 30000
    # No wrongly matched stripe on the plane (the floor under the objects).
    st, m = cloud.segments, cloud.matches
    from stripeline.sim.oneshot_eval import true_stripe_of_runs

    truth = true_stripe_of_runs(st, c1, paper_pat)
    on_plane = _plane_objects(cloud, scene, rig.cam1)
    for s in np.flatnonzero(on_plane & (m.stripe >= 0)):
        t = truth[st.segment == s]
        t = t[t >= 0]
        assert len(t) == 0 or np.bincount(t).argmax() == m.stripe[s]
    r = cloud.report
    for key in ("points", "stripes_seen", "stripes_matched", "conflicts_removed", "time_s"):
        assert key in r
    assert r["stripes_matched"] <= r["stripes_seen"] and r["points"] == len(cloud.points)


def test_plane_has_no_wrong_match(rig, paper_pat):
    small = rig.with_camera_size(512, 384)
    scene = Scene([Plane((0, 0, 30), (0.15, 0.05, 1), (0.75, 0.75, 0.75))], seed=11)
    c1, c2 = _pair(small, scene, paper_pat)
    cloud = Reconstructor(small, paper_pat).run(c1.image, c2.image)
    ev = evaluate(cloud, c1, scene, small.cam1, paper_pat)
    assert ev["matched_wrongly"] == 0 and ev["share_correct"] >= 0.95 and ev["rms_mm"] <= 0.3, ev


def test_paper_colour_only_check_is_weaker(rig, paper_pat, full_demo):
    """The paper's check (colour alone) against ours (colour and stripe centre): ours matches more right."""
    from stripeline.edge.oneshot.match import MatchParams

    scene, c1, c2, ours = full_demo
    paper = Reconstructor(rig, paper_pat, MatchParams(centre_tol=None)).run(c1.image, c2.image)
    ev_p = evaluate(paper, c1, scene, rig.cam1, paper_pat)
    ev_o = evaluate(ours, c1, scene, rig.cam1, paper_pat)
    assert ev_o["share_correct"] >= ev_p["share_correct"]
    assert ev_o["matched_wrongly"] <= ev_p["matched_wrongly"]


def test_debruijn_pattern_decodes_with_and_without_camera_two(rig, db_pat):
    small = rig.with_camera_size(512, 384)
    scene = demo_scene()
    c1, c2 = _pair(small, scene, db_pat)
    rec = Reconstructor(small, db_pat)
    both = rec.run(c1.image, c2.image)
    ev = evaluate(both, c1, scene, small.cam1, db_pat)
    assert both.report["matched_by_code"] > 0.7 * both.report["stripes_matched"]
    assert ev["share_correct"] >= 0.95 and ev["rms_mm"] <= 0.3, ev
    # Camera II sees nothing (covered): the code alone still names the stripes.
    dark = np.zeros_like(c2.image)
    alone = rec.run(c1.image, dark)
    ev1 = evaluate(alone, c1, scene, small.cam1, db_pat)
    assert ev1["share_correct"] >= 0.85 and ev1["matched_wrongly"] <= 0.02 * ev1["visible_stripes"], ev1
    # The repeating pattern cannot do that: without camera II nothing is confirmed.
    assert Reconstructor(small, db_pat, use_code=False).run(c1.image, dark).report["stripes_matched"] == 0


def test_images_must_fit_the_rig(rig, paper_pat):
    rec = Reconstructor(rig, paper_pat)
    with pytest.raises(ReconstructionError, match="aspect ratio"):
        rec.run(np.zeros((100, 300, 3), np.uint8), np.zeros((768, 1024, 3), np.uint8))
    with pytest.raises(ReconstructionError, match="8-bit colour"):
        rec.run(np.zeros((768, 1024), np.uint8), np.zeros((768, 1024, 3), np.uint8))


def test_nothing_to_see_gives_no_points(rig, paper_pat, db_pat):
    black = np.zeros((384, 512, 3), np.uint8)
    noise = np.random.default_rng(0).integers(0, 256, (384, 512, 3), dtype=np.uint8)
    small = rig.with_camera_size(512, 384)
    for pat in (paper_pat, db_pat):
        assert Reconstructor(small, pat).run(black, black).report["points"] == 0
        # Random colour noise has runs of every colour, but no stripe that camera II confirms.
        assert Reconstructor(small, pat).run(noise, noise).report["stripes_matched"] == 0


def test_coloured_surfaces_and_ambient_light(rig, paper_pat):
    """A reddish box and ball (albedo 0.9, 0.5, 0.5) under twice the ambient light still decode."""
    from stripeline.sim.oneshot_render import Box, Sphere

    small = rig.with_camera_size(512, 384)
    red = (0.9, 0.5, 0.5)
    scene = Scene([Plane((0, 0, 0), (0, 0, 1), (0.8, 0.8, 0.8)), Box((-20, 10, 30), (150, 120, 60), 0.2, red),
                   Sphere((120, -60, 40), 40, red)], ambient=(0.06, 0.06, 0.06), seed=4)
    c1, c2 = _pair(small, scene, paper_pat)
    cloud = Reconstructor(small, paper_pat).run(c1.image, c2.image)
    ev = evaluate(cloud, c1, scene, small.cam1, paper_pat)
    assert ev["share_correct"] >= 0.95, ev
    # The red surfaces shift the stripes' hues: a few stripes on them may be mismatched (how many
    # depends on the colour table; their points then spoil the RMS, so it is not asserted here: see
    # docs/oneshot.md, Limits), but none on the grey floor, and the right ones stay precise.
    assert ev["matched_wrongly"] <= 0.03 * ev["visible_stripes"], ev
    assert ev["rms_correct_mm"] <= 0.3, ev
    from stripeline.sim.oneshot_eval import true_stripe_of_runs

    st, m = cloud.segments, cloud.matches
    truth = true_stripe_of_runs(st, c1, paper_pat)
    for s in np.flatnonzero(_plane_objects(cloud, scene, small.cam1) & (m.stripe >= 0)):
        t = truth[st.segment == s]
        t = t[t >= 0]
        assert len(t) == 0 or np.bincount(t).argmax() == m.stripe[s]


def test_scene_files_are_checked(tmp_path):
    from stripeline.sim.oneshot_render import SceneError

    f = tmp_path / "scene.json"
    f.write_text('{"objects": [{"kind": "sphere", "centre": [0, 0, 10], "radius": 5}], "noise": 0.5}')
    sc = Scene.load(f)
    assert sc.noise == 0.5 and sc.objects[0].radius == 5
    assert np.isclose(sc.distance(np.array([[0.0, 0.0, 20.0]]))[0], 5.0)
    f.write_text('{"objects": [{"kind": "torus"}]}')
    with pytest.raises(SceneError, match="kind must be one of"):
        Scene.load(f)
    f.write_text('{"objects": [{"kind": "sphere", "centre": [0, 0, 0]}]}')
    with pytest.raises(SceneError, match="sphere"):
        Scene.load(f)

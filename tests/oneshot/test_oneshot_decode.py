"""Stripe decoding against the renderer's ground truth: run colours, sub-pixel centres, segments, De Bruijn votes."""

import numpy as np
import pytest

from stripeline.edge.oneshot.decode import decode
from stripeline.edge.oneshot.match import debruijn_votes
from stripeline.sim.oneshot_eval import true_stripe_of_runs
from stripeline.sim.oneshot_render import Plane, Scene, Sphere, projector_depth, render


@pytest.fixture(scope="module")
def small(rig):
    return rig.with_camera_size(512, 384)


def _scene():
    return Scene([Plane((0, 0, 10), (0.1, -0.05, 1), (0.8, 0.8, 0.8)), Sphere((-40, 20, 50), 45, (0.85, 0.8, 0.75))],
                 seed=5)


def _truth_u(st, cap):
    xs = st.x - 0.5
    i0 = np.clip(np.floor(xs).astype(int), 0, cap.proj_u.shape[1] - 2)
    f = xs - i0
    return cap.proj_u[st.row, i0] * (1 - f) + cap.proj_u[st.row, i0 + 1] * f


def test_runs_have_the_right_colour_and_a_subpixel_centre(small, paper_pat):
    cap = render(small, _scene(), paper_pat.to_image(), "cam1")
    st = decode(cap.image, paper_pat.colours)
    truth = true_stripe_of_runs(st, cap, paper_pat)
    on = truth >= 0
    assert on.mean() > 0.97  # nearly every run is a stripe, not noise or a gap
    assert (st.colour[on] == paper_pat.colour[truth[on]]).mean() > 0.99
    # Centre of the run against the true projector column, in projector pixels.
    err = _truth_u(st, cap)[on] - paper_pat.centres[truth[on]]
    err = err[np.isfinite(err)]
    assert abs(np.median(err)) < 0.05 and np.percentile(np.abs(err), 90) < 0.35
    # Segments hold one stripe each (forks are cut), and a long one spans many rows.
    pure = []
    for s in range(len(st.seg_len)):
        t = truth[st.segment == s]
        pure.append(np.mean(t == np.bincount(t[t >= 0]).argmax()) if np.any(t >= 0) else 0)
    assert np.mean(np.array(pure) > 0.95) > 0.95
    assert st.seg_len.max() > 200


def test_label_and_centre_images_paint_the_runs(small, paper_pat):
    cap = render(small, _scene(), paper_pat.to_image(), "cam2")
    st = decode(cap.image, paper_pat.colours)
    lab, cen = st.label_image(), st.centre_image()
    ok = st.colour >= 0
    mid = (st.start + st.stop) // 2
    assert np.array_equal(lab[st.row[ok], mid[ok]], st.colour[ok] + 1)
    assert np.allclose(cen[st.row[ok], st.start[ok]], st.x[ok])
    assert np.isnan(cen[lab == 0]).all()


def test_debruijn_windows_name_the_stripes_from_one_camera(small, db_pat):
    scene = _scene()
    cap = render(small, scene, db_pat.to_image(), "cam1", projector_depth(small, scene))
    st = decode(cap.image, db_pat.colours)
    best, share, votes, _ = debruijn_votes(st, db_pat)
    truth = true_stripe_of_runs(st, cap, db_pat)
    named = (best >= 0) & (share >= 0.6) & (votes >= 3)
    seg_truth = np.array([np.bincount(truth[(st.segment == s) & (truth >= 0)], minlength=len(db_pat)).argmax()
                          for s in range(len(st.seg_len))])
    assert named.mean() > 0.8
    assert (best[named] == seg_truth[named]).mean() > 0.98

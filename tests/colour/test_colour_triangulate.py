"""The tabled column planes agree with oneshot's ColumnPlanes (their reference) to a micrometre."""

import numpy as np

from stripeline.edge.colour.triangulate import TablePlanes, transform
from stripeline.edge.oneshot.procam import from_fields
from stripeline.edge.oneshot.single import ColumnPlanes


def test_tabled_planes_match_column_planes(head_rig, pattern):
    cal = from_fields(head_rig.procam(), "truth")
    cols = pattern.edges - 0.5
    planes = TablePlanes(cal, cols)
    rng = np.random.default_rng(1)
    n = 3000
    row = rng.integers(0, 480, n)
    x = rng.uniform(0, 639, n)
    k = rng.integers(0, len(cols), n)
    pts, res = planes.triangulate_edges(row, x, k)
    ref, ref_res = ColumnPlanes(cal).triangulate(np.column_stack([x, row.astype(float)]), cols[k])
    # where the head looks: 300..440 mm (the belt at 420, parts up to 120 mm high) and inside the projector
    with np.errstate(invalid="ignore"):
        both = np.isfinite(res) & np.isfinite(ref_res) & (ref_res < 0.05) & (ref[:, 2] > 300) & (ref[:, 2] < 440)
        uv = ColumnPlanes(cal).project(np.where(both[:, None], ref, 1.0))
    both &= (uv[:, 1] > 0) & (uv[:, 1] < 768)
    assert both.sum() > 300
    assert np.abs(pts[both] - ref[both]).max() < 1e-3
    assert res[both].max() < 0.01


def test_project_and_transform_match_their_matrix_forms(head_rig, pattern):
    # TablePlanes.project and transform() spell out ColumnPlanes.project's and `@`'s arithmetic (one core):
    # the same numbers to float noise, on points in front of and behind the projector
    cal = from_fields(head_rig.procam(), "truth")
    planes = TablePlanes(cal, pattern.edges - 0.5)
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-200, 200, 5000), rng.uniform(-150, 150, 5000), rng.uniform(-50, 500, 5000)])
    ref = ColumnPlanes(cal).project(pts)
    got = planes.project(pts)
    fin = np.isfinite(ref)
    assert fin.sum() > 9000
    assert np.array_equal(fin, np.isfinite(got))
    assert np.allclose(got[fin], ref[fin], rtol=1e-12, atol=1e-9)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    t = rng.normal(size=3) * 100
    assert np.allclose(transform(pts, R, t), pts @ R.T + t, rtol=0, atol=1e-10)
    assert np.allclose(transform(pts, R), pts @ R.T, rtol=0, atol=1e-10)
    assert transform(np.zeros((0, 3)), R, t).shape == (0, 3)

"""The tabled column planes agree with oneshot's ColumnPlanes (their reference) to a micrometre."""

import cv2
import numpy as np

from stripeline.edge.colour.triangulate import TablePlanes
from stripeline.edge.oneshot.procam import from_fields
from stripeline.edge.oneshot.single import ColumnPlanes, transform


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


def test_project_and_transform_match_opencv_and_matrix_forms(head_rig, pattern):
    # ColumnPlanes.project (which TablePlanes uses) is OpenCV's lens model in numpy, and transform() spells out
    # `@` (one core): the same numbers as cv2.projectPoints and the matrix product, to float noise
    cal = from_fields(head_rig.procam(), "truth")
    planes = TablePlanes(cal, pattern.edges - 0.5)
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-200, 200, 5000), rng.uniform(-150, 150, 5000), rng.uniform(-50, 500, 5000)])
    in_front = (pts @ cal.R.T + cal.T)[:, 2] > 50.0
    assert in_front.sum() > 3000
    p = cal.projector
    ref, _ = cv2.projectPoints(pts[in_front].reshape(-1, 1, 3), cv2.Rodrigues(cal.R)[0], cal.T, p.K, p.dist)
    got = planes.project(pts[in_front])
    assert np.allclose(got, ref.reshape(-1, 2), rtol=1e-10, atol=1e-7)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    t = rng.normal(size=3) * 100
    assert np.allclose(transform(pts, R, t), pts @ R.T + t, rtol=0, atol=1e-10)
    assert np.allclose(transform(pts, R), pts @ R.T, rtol=0, atol=1e-10)
    assert transform(np.zeros((0, 3)), R, t).shape == (0, 3)

"""The tabled column planes agree with oneshot's ColumnPlanes (their reference) to a micrometre."""

import numpy as np

from stripeline.edge.colour.triangulate import TablePlanes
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

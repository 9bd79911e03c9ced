"""Camera rays and projector column planes as tables, for the colour head's fixed pattern: triangulation in numpy.

The same geometry as stripeline.edge.oneshot.single.ColumnPlanes (a column's tangent plane at the point's
projector row, then Newton steps along the camera ray through the projector's distortion model), with
cv2.undistortPointsIter taken out of the per-shot path: the camera's rays are a per-pixel table (linear
between columns: edges lie on integer rows), and each pattern edge's column plane normal a table over the
projector's rows; one Newton step (ColumnPlanes takes two; the second moves a point by under 1e-6 mm).
tests/colour/test_colour_triangulate.py holds it to ColumnPlanes to a micrometre.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..oneshot.procam import ProcamCalibration
from ..oneshot.single import UNDISTORT, ColumnPlanes

ROW_STEP = 16  # projector rows between the table's plane normals (normals change slowly along a column)


class TablePlanes(ColumnPlanes):
    """ColumnPlanes for a fixed set of projector columns (a pattern's edges) with tabled rays and normals."""

    def __init__(self, cal: ProcamCalibration, columns: np.ndarray):
        super().__init__(cal)
        w, h = cal.camera.size
        gx, gy = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pix = np.column_stack([gx.ravel(), gy.ravel()]).reshape(-1, 1, 2)
        und = cv2.undistortPointsIter(pix, cal.camera.K, cal.camera.dist, None, None, UNDISTORT)
        self.ray_table = und.reshape(h, w, 2)
        self.columns = np.asarray(columns, np.float64)
        pw, ph = cal.projector.size
        self.rows = np.arange(-2 * ROW_STEP, ph + 2 * ROW_STEP + 1, ROW_STEP, dtype=np.float64)
        uu, vv = np.meshgrid(self.columns, self.rows, indexing="ij")
        a = self._proj_rays(np.column_stack([uu.ravel(), vv.ravel() - 15]))
        b = self._proj_rays(np.column_stack([uu.ravel(), vv.ravel() + 15]))
        self.normals = (np.cross(a, b) @ cal.R).reshape(len(self.columns), len(self.rows), 3)

    def table_rays(self, row: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Rays (z = 1) of sub-pixel columns x on integer rows, linear between the tabled pixel columns."""
        w = self.ray_table.shape[1]
        r = np.clip(np.asarray(row, np.intp), 0, self.ray_table.shape[0] - 1)
        x = np.clip(np.asarray(x, np.float64), 0.0, w - 1.0)
        j = np.minimum(np.floor(x).astype(np.intp), w - 2)
        f = (x - j)[:, None]
        xy = self.ray_table[r, j] * (1 - f) + self.ray_table[r, j + 1] * f
        return np.column_stack([xy, np.ones(len(xy))])

    def _normal(self, k: np.ndarray, v: np.ndarray) -> np.ndarray:
        pos = np.clip((v - self.rows[0]) / ROW_STEP, 0.0, len(self.rows) - 1.001)
        i = pos.astype(np.intp)
        f = (pos - i)[:, None]
        return self.normals[k, i] * (1 - f) + self.normals[k, i + 1] * f

    def triangulate_edges(self, row: np.ndarray, x: np.ndarray, k: np.ndarray, *, newton: int = 1):
        """Camera-frame points (N, 3) where pixels (x, row) meet the planes of tabled columns k; |u residual| px."""
        k = np.asarray(k, np.intp)
        if len(k) == 0:
            return np.zeros((0, 3)), np.zeros(0)
        d = self.table_rays(row, x)
        u = self.columns[k]
        C = self.centre
        v = np.full(len(k), self.cal.projector.K[1, 2])
        t = np.full(len(k), np.nan)
        for _ in range(3):
            nrm = self._normal(k, v)
            den = np.einsum("ij,ij->i", nrm, d)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(np.abs(den) > 1e-9, (nrm[:, 0] * C[0] + nrm[:, 1] * C[1] + nrm[:, 2] * C[2]) / den, np.nan)
            good = np.isfinite(t) & (t > 0)
            if good.any():
                v[good] = self.project(t[good, None] * d[good])[:, 1]
        return self.onto_columns(t, d, u, newton=newton)

"""Triangulation of camera rays against projector stripes: each stripe's light surface, exact under projector distortion."""

from __future__ import annotations

import numpy as np

from .model import Device, rowmul


class StripeSurfaces:
    """The light surface of every projector stripe centre column, in the projector's undistorted sensor plane.

    A column of the (distorted) DMD is a curve in undistorted coordinates: xu = c0 + c2 yu^2 + c4 yu^4
    (even in yu because the distortion is radial).  A camera ray projects to a line there; the point
    where line and curve meet fixes the depth.  The fit is exact to ~1e-6 mm on the DMD.
    """

    def __init__(self, projector: Device, columns):
        self.projector = projector
        cols = np.asarray(columns, float)
        xd, _ = projector.pixel_to_sensor(cols, np.zeros_like(cols))
        yd = np.linspace(-0.6, 0.6, 41) * projector.height_mm
        XD, YD = np.meshgrid(xd, yd, indexing="ij")
        xu, yu = projector.undistort(XD, YD)
        self.coef = np.empty((len(cols), 3))
        for j in range(len(cols)):
            a = np.stack([np.ones_like(yu[j]), yu[j] ** 2, yu[j] ** 4], axis=1)
            self.coef[j] = np.linalg.lstsq(a, xu[j], rcond=None)[0]
        self.fit_error_mm = float(np.abs(self.coef[:, None, 0] + self.coef[:, None, 1] * yu**2
                                         + self.coef[:, None, 2] * yu**4 - xu).max())

    def ray_setup(self, origin, dirs):
        """Projector-frame origin A (3,) and directions B (N, 3) of camera rays, for `depth`."""
        p = self.projector
        return (np.asarray(origin, float) - p.centre) @ p.R, rowmul(np.asarray(dirs, float), p.R)

    def depth(self, A, B, j, iterations: int = 3):
        """Distance t along each ray (B broadcast against stripe indices j) to stripe j's surface.

        NaN where the ray does not meet the surface in front of both devices.
        """
        f = self.projector.f
        c = self.coef[j]
        c0, c2, c4 = c[..., 0], c[..., 1], c[..., 2]
        bx, by, bz = B[..., 0], B[..., 1], B[..., 2]
        if j.ndim > bx.ndim:
            bx, by, bz = bx[..., None], by[..., None], bz[..., None]
        xt = c0
        with np.errstate(divide="ignore", invalid="ignore"):
            for _ in range(iterations):
                t = (xt * A[2] - f * A[0]) / (f * bx - xt * bz)
                pz = A[2] + t * bz
                yu = f * (A[1] + t * by) / pz
                y2 = yu * yu
                xt = c0 + y2 * (c2 + c4 * y2)
            t = (xt * A[2] - f * A[0]) / (f * bx - xt * bz)
            pz = A[2] + t * bz
        return np.where((t > 0) & (pz < 0), t, np.nan)

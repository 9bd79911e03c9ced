"""Belt-fixed map coordinates: where a camera-frame point sits on the belt, given the encoder count.

The map frame moves with the belt, so a part keeps its coordinates while it travels:
    x  across the belt, y  along the motion (a point reaching the laser later has a larger y),
    z  height above the belt.  (x, y, z) is right-handed.
y is offset so that a point on the belt at map y = Y lies under the laser line (at x = 0) exactly when
the belt has travelled Y mm, i.e. when encoder * mm_per_count == Y. The renderer places parts in this
frame and the pipeline measures in it, so ground truth and measurements compare directly.
"""

from __future__ import annotations

import numpy as np

from ..calibration import Calibration
from ..errors import CalibrationError


class BeltMap:
    """Affine map between camera coordinates and belt-fixed map coordinates at a given encoder count."""

    def __init__(self, calibration: Calibration) -> None:
        if calibration.laser_plane is None:
            raise CalibrationError("the laser pipeline needs 'laser_plane' in the calibration")
        self.rotation, self.origin = calibration.belt_frame()
        self.mm_per_count = calibration.mm_per_count
        # Belt-frame displacement per count (z is ~0: the motion lies in the belt plane).
        self.motion_belt = self.rotation @ calibration.motion_per_count
        laser = calibration.laser_plane
        n_belt = self.rotation @ laser.normal  # laser normal in belt-frame axes
        if abs(n_belt[1]) < 1e-9:
            raise CalibrationError("'laser_plane' runs along the motion: the light sheet must cross the belt")
        # y (belt frame) where the light sheet meets the belt at x = 0.
        self.y_laser = float((laser.d - laser.normal @ self.origin) / n_belt[1])

    def belt_frame(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera points (N, 3) -> belt-frame points at the current instant (no encoder shift)."""
        return (np.asarray(points_cam, dtype=np.float64) - self.origin) @ self.rotation.T

    def belt_to_map(self, belt_pts: np.ndarray, encoder) -> np.ndarray:
        """Belt-frame points (N, 3) seen at `encoder` (scalar or (N,)) -> map points (N, 3)."""
        enc = np.asarray(encoder, dtype=np.float64).reshape(-1, 1)
        fixed = belt_pts - enc * self.motion_belt  # undo the travel so far: belt-fixed coordinates
        out = np.empty_like(fixed)
        out[:, 0] = -fixed[:, 0]
        out[:, 1] = self.y_laser - fixed[:, 1]
        out[:, 2] = fixed[:, 2]
        return out

    def to_map(self, points_cam: np.ndarray, encoder) -> np.ndarray:
        return self.belt_to_map(self.belt_frame(points_cam), encoder)

    def map_to_belt(self, map_pts: np.ndarray, encoder) -> np.ndarray:
        map_pts = np.asarray(map_pts, dtype=np.float64).reshape(-1, 3)
        enc = np.asarray(encoder, dtype=np.float64).reshape(-1, 1)
        fixed = np.column_stack([-map_pts[:, 0], self.y_laser - map_pts[:, 1], map_pts[:, 2]])
        return fixed + enc * self.motion_belt

    def from_map(self, map_pts: np.ndarray, encoder) -> np.ndarray:
        """Map points (N, 3) -> camera points (N, 3) when the belt is at `encoder` (may be fractional)."""
        return self.map_to_belt(map_pts, encoder) @ self.rotation + self.origin

    def vector_to_map(self, vec_cam: np.ndarray) -> np.ndarray:
        """A camera-frame direction (N, 3) -> map-frame direction."""
        b = np.asarray(vec_cam, dtype=np.float64).reshape(-1, 3) @ self.rotation.T
        return np.column_stack([-b[:, 0], -b[:, 1], b[:, 2]])

"""The printed board's expected appearance in a view (albedo per pixel), from its pose and the camera model."""

from __future__ import annotations

import cv2
import numpy as np

from ..calibration import Calibration
from .board import Board

TEXTURE_PX_PER_MM = 4.0


def board_albedo(board: Board, rotation: np.ndarray, translation: np.ndarray, calib: Calibration,
                 shape: tuple[int, int]) -> np.ndarray:
    """Per pixel of an image of `shape` (h, w): the print's albedo (0 black .. 1 white), NaN off the board."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    rays = calib.rays(np.column_stack([u.ravel(), v.ravel()]).astype(np.float64))
    normal = rotation[:, 2]
    denom = rays @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = float(normal @ translation) / denom
    local = (rays * depth[:, None] - translation) @ rotation
    texture = board.image(TEXTURE_PX_PER_MM).astype(np.float32) / 255.0
    map_x = (local[:, 0] * TEXTURE_PX_PER_MM - 0.5).astype(np.float32).reshape(h, w)
    map_y = (local[:, 1] * TEXTURE_PX_PER_MM - 0.5).astype(np.float32).reshape(h, w)
    albedo = cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    albedo[~(depth.reshape(h, w) > 0)] = np.nan
    return albedo

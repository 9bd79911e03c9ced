"""heightmap.png: the height map as a colour picture, each part's outline, id and class drawn on it.

The picture a user opens first: heights in a colour map (belt dark, the tallest part bright; unseen cells
grey), a scale bar of heights, and per part its outline (the footprint's contour) with "id class". Rows
are map y (later material lower in the picture), columns map x, one cell a pixel, scaled up to be read.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

UNSEEN_BGR = (90, 90, 90)
OUTLINE_BGR = (255, 255, 255)


def render_heightmap(z: np.ndarray, parts=(), *, scale: int | None = None, z_max: float | None = None) -> np.ndarray:
    """BGR uint8 picture of heights z (NaN unseen); parts: (mask over z's grid, id, class name) each."""
    z = np.asarray(z, dtype=np.float32)
    if z.ndim != 2 or z.size == 0:
        raise ValueError(f"a height map picture needs a 2-D map, got shape {z.shape}")
    seen = np.isfinite(z)
    top = float(z_max) if z_max is not None else (float(np.nanpercentile(z[seen], 99.9)) if seen.any() else 1.0)
    top = max(top, 1.0)
    level = np.clip(np.where(seen, z, 0.0) / top, 0.0, 1.0)
    picture = cv2.applyColorMap((level * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    picture[~seen] = UNSEEN_BGR
    if scale is None:
        scale = max(1, min(4, 1200 // max(z.shape)))
    picture = cv2.resize(picture, (z.shape[1] * scale, z.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    for mask, part_id, class_name in parts:
        mask = np.asarray(mask, dtype=np.uint8)
        big = cv2.resize(mask, (z.shape[1] * scale, z.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(picture, contours, -1, OUTLINE_BGR, max(1, scale // 2))
        rows, cols = np.nonzero(mask)
        if len(rows):
            label = f"{part_id} {class_name}"
            at = (int(cols.min() * scale), max(12, int(rows.min() * scale) - 4))
            cv2.putText(picture, label, at, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(picture, label, at, cv2.FONT_HERSHEY_SIMPLEX, 0.45, OUTLINE_BGR, 1, cv2.LINE_AA)
    # the height scale along the bottom: 0 .. top mm
    bar_h = 18
    bar = cv2.applyColorMap(np.tile(np.linspace(0, 255, picture.shape[1]).astype(np.uint8), (bar_h, 1)),
                            cv2.COLORMAP_VIRIDIS)
    cv2.putText(bar, "0 mm", (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, OUTLINE_BGR, 1, cv2.LINE_AA)
    text = f"{top:.1f} mm"
    cv2.putText(bar, text, (max(0, picture.shape[1] - 8 * len(text)), 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                cv2.LINE_AA)
    return np.vstack([picture, bar])


def write_heightmap_png(path, z: np.ndarray, parts=(), **options) -> Path:
    """Write render_heightmap(...) as PNG; raises OSError naming the file if it cannot be written."""
    path = Path(path)
    if not cv2.imwrite(str(path), render_heightmap(z, parts, **options)):
        raise OSError(f"{path}: could not write the height map picture")
    return path

"""The dashboard's height-map pictures, drawn without OpenCV: pixel for pixel what the OpenCV version drew."""

from array import array

import cv2
import numpy as np
import pytest

from stripeline.host.picture import colorscale_png, finite_range, heightmap_png


def opencv_picture(hm: np.ndarray, lo: float, hi: float, max_side: int = 480) -> np.ndarray:
    """The dashboard's picture as it was drawn with OpenCV (BGR): viridis between lo and hi, unseen grey, nearest."""
    span = max(hi - lo, 1e-6)
    finite = np.isfinite(hm)
    scaled = np.zeros(hm.shape, np.uint8)
    scaled[finite] = np.clip((hm[finite].astype(np.float64) - lo) / span * 255.0, 0, 255).astype(np.uint8)
    rgb = cv2.applyColorMap(scaled, cv2.COLORMAP_VIRIDIS)
    rgb[~finite] = (64, 64, 64)
    scale = max_side / max(hm.shape)
    return cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def decoded(png: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None, "not a readable PNG"
    return image


@pytest.mark.parametrize("shape", [(30, 40), (5, 7), (3, 3), (1, 1), (37, 53), (1, 200), (700, 1000)])
def test_heightmap_picture_matches_opencv(shape):
    rng = np.random.default_rng(sum(shape))
    hm = rng.uniform(-1.0, 9.0, shape).astype(np.float32)
    hm[rng.random(shape) < 0.1] = np.nan
    if hm.size > 1:
        hm.flat[1] = np.inf                       # not seen either: grey, and not a scale end
    cells = array("f", hm.tobytes())
    lo, hi = finite_range(cells)
    seen = hm[np.isfinite(hm)]
    assert (lo, hi) == ((float(seen.min()), float(seen.max())) if seen.size else (0.0, 0.0))
    mine = decoded(heightmap_png(cells, *shape, lo, hi))
    want = opencv_picture(hm, lo, hi)
    assert mine.shape == want.shape and max(mine.shape[:2]) == 480
    assert np.array_equal(mine, want)


def test_flat_and_unseen_maps_draw():
    flat = array("f", [2.0] * 12)
    assert np.array_equal(decoded(heightmap_png(flat, 3, 4, *finite_range(flat))),
                          opencv_picture(np.full((3, 4), 2.0, np.float32), 2.0, 2.0))
    unseen = array("f", [float("nan")] * 6)
    assert finite_range(unseen) == (0.0, 0.0)
    assert (decoded(heightmap_png(unseen, 2, 3, 0.0, 0.0)) == 64).all()


def test_colour_scale_matches_opencv():
    ramp = np.linspace(255, 0, 256).astype(np.uint8)[:, None].repeat(24, axis=1)
    assert np.array_equal(decoded(colorscale_png()), cv2.applyColorMap(ramp, cv2.COLORMAP_VIRIDIS))

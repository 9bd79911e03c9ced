"""segment's own dilation and hole filling (issue 16: a tenth of scipy's cost) give scipy's, cell for cell."""

import numpy as np
import pytest
from scipy import ndimage

from stripeline.edge.parts.segment import _dilated_square, _holes_filled

SHAPES = [(0, 0), (0, 5), (1, 1), (1, 7), (2, 2), (3, 9), (5, 5), (41, 37), (98, 120), (112, 154)]


def masks():
    rng = np.random.default_rng(4)
    for shape in SHAPES:
        for share in (0.02, 0.1, 0.5, 0.9, 1.0):
            mask = rng.random(shape) < share
            if min(shape) > 10:   # a part-like blob with holes and a notch, beside the noise
                yy, xx = np.mgrid[:shape[0], :shape[1]]
                blob = ((yy - shape[0] / 2) ** 2 + (xx - shape[1] / 2) ** 2) < (shape[0] / 3) ** 2
                mask = mask | (blob & (rng.random(shape) < 0.9))
            yield mask


@pytest.mark.parametrize("reach", [1, 2, 3, 5])
def test_the_square_dilation_is_scipys(reach):
    square = np.ones((2 * reach + 1, 2 * reach + 1), bool)
    for mask in masks():
        assert np.array_equal(_dilated_square(mask, reach), ndimage.binary_dilation(mask, structure=square))


def test_the_hole_filling_is_scipys():
    for mask in masks():
        assert np.array_equal(_holes_filled(mask), ndimage.binary_fill_holes(mask))
    ring = np.zeros((7, 7), bool)
    ring[1:6, 1:6] = True
    ring[3, 3] = False
    assert _holes_filled(ring)[3, 3] and _holes_filled(ring).sum() == 25    # it does fill: the hole is the part's

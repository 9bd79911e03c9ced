"""The colour head's edge finder is oneshot.single.find_edges (local normalisation), to the bit."""

import numpy as np

from stripeline.edge.colour.edges import find_edges_local
from stripeline.edge.oneshot.single import find_edges, normalise


def test_same_edges_as_single_find_edges(part_shots):
    for kind, parts, scene, image, truth in part_shots[:2]:
        norm, valid = normalise(image[100:400, 50:600])
        a = find_edges(norm, valid, local=True)
        b = find_edges_local(norm, valid)
        assert len(a.x) > 1000
        np.testing.assert_array_equal(a.row, b.row)
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(a.code, b.code)
        np.testing.assert_allclose(a.conf, b.conf, rtol=0, atol=1e-6)

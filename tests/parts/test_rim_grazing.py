"""A lit wall the camera sees nearly edge-on (parts.rim.wall_points): two samples a column still place it."""

import numpy as np

from stripeline.edge.parts.rim import wall_points


def test_a_wall_seen_twice_a_column_is_found():
    """Bench seed 1086's wedge: its lit wall 3 deg off the camera's line of sight gives 2 samples a column (frames
    14 and 15 at x = 13 mm: y 28.76 / 28.79, z 0.32 / 0.96), then the top 0.4 mm past the wall. Before, walls of fewer
    than 3 samples a column were none, and the max read 0.16 mm low; a stray column's pair is still dropped."""
    rng = np.random.default_rng(1)
    pitch = 0.2
    xs = np.arange(40) * pitch
    ys = np.arange(60) * pitch
    mask = np.zeros((60, 40), bool)
    mask[11:50, 5:35] = True  # the map's outline starts a cell past the wall at y = 2.0

    def plane(x, y):
        return 10.0 + 0.0 * x + 0.0 * y

    rows_y, rows_z = [], []
    for k in range(2):
        y = np.full(40, np.nan)
        z = np.full(40, np.nan)
        y[5:35] = 2.0 + rng.normal(0, 0.02, 30)
        z[5:35] = 0.3 + 0.6 * k
        y[20] = 3.5 + 0.05 * k  # one column's pair lies elsewhere (a reflection)
        rows_y.append(y)
        rows_z.append(z)
    wx, wy = wall_points(plane, slice(0, 40), xs, ys, mask, (np.arange(2), rows_y, rows_z), edge_mm=0.25,
                         below_mm=0.3)
    assert len(wx) >= 25 and not np.any(np.isclose(wx, xs[20]))
    assert np.all(np.abs(wy - 2.0) < 0.05)

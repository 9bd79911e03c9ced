"""A curved top's range (parts.measure, robust tops): from its apex down to where the top meets its rim."""

import numpy as np
import pytest

from stripeline.edge.laser.scan import HeightMap
from stripeline.edge.parts.measure import measure
from stripeline.edge.parts.segment import SegmentParams, segment

PITCH = (0.2, 0.2)
EDGE = SegmentParams.edge_mm


def spherical(radius: float, sagitta: float, wall: float, noise: float, seed: int):
    """A cylinder wall of height `wall` (0: a cap falling to the belt) under a spherical top of `sagitta` over a
    disc of `radius`, centred at (16.03, 15.91) mm, cell noise `noise`."""
    rng = np.random.default_rng(seed)
    xs = np.arange(170) * PITCH[0]
    x, y = np.meshgrid(xs, xs)
    r2 = (x - 16.03) ** 2 + (y - 15.91) ** 2
    rho = (radius ** 2 + sagitta ** 2) / (2 * sagitta)
    top = wall + np.sqrt(np.clip(rho ** 2 - r2, 0, None)) - (rho - sagitta)
    z = np.where(r2 <= radius ** 2, np.clip(top, 0.0, None), 0.0) + rng.normal(0.0, noise, x.shape)
    return HeightMap(z.astype(np.float32), 0.0, 0.0, PITCH)


@pytest.mark.parametrize("radius, sagitta", [(10.0, 6.0), (12.0, 4.0), (14.0, 9.0)])
def test_a_caps_range_runs_down_to_its_rim(radius, sagitta):
    """A cap's top falls to the belt; its footprint (and the truth's range) ends at edge_mm. Before, the inset
    top's 1st-99th percentile: 0.6-1.6 mm short on these (bench caps 1002, 1086: 5 mm, classed wrong)."""
    hm = spherical(radius, sagitta, 0.0, 0.03, seed=int(radius))
    (region,) = segment(hm)
    m = measure(hm, region)
    assert m["top_model"] == "robust"
    assert m["top_range_mm"] == pytest.approx(sagitta - EDGE, abs=0.15)


@pytest.mark.parametrize("wall, sagitta", [(8.0, 1.5), (20.0, 6.0)])
def test_a_domes_range_is_its_cap_over_the_wall(wall, sagitta):
    """A dome's top ends at its wall's top: the range is the spherical cap's sagitta, not apex minus the wall's
    foot (the map's outline cells on the wall leave the sphere and are not its rim; before: 0.2-1 mm short)."""
    hm = spherical(12.0, sagitta, wall, 0.03, seed=int(wall))
    (region,) = segment(hm)
    m = measure(hm, region)
    assert m["top_model"] == "robust"
    assert m["top_range_mm"] == pytest.approx(sagitta, abs=0.15)

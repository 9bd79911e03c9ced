"""The colour head's fixtures: the rendered rig (truth), its pattern, and seeded shots rendered once per session.

Renders come from stripeline.sim.colour_head (procam_render's rays and cv2.projectPoints, each part's own
exact convex entry): none of the code under test (stripeline.edge.colour, oneshot.single) draws them.
"""

import numpy as np
import pytest

from stripeline.edge.colour.head import ColourHead
from stripeline.edge.colour.rig import ColourRig
from stripeline.edge.oneshot.transitions import transition_pattern
from stripeline.sim.colour_head import (HeadRig, HeadScene, part_scene, random_albedo, random_part, render_shot,
                                        truth_measurements, truth_section)

MM_PER_COUNT = 0.05
PITCH = 0.21  # the paper rig's laser map pitch
KINDS = ("box", "cylinder", "dome", "step")


@pytest.fixture(scope="session")
def mm_per_count():
    return MM_PER_COUNT


@pytest.fixture(scope="session")
def pitch():
    return PITCH


@pytest.fixture(scope="session")
def head_rig():
    return HeadRig()


@pytest.fixture(scope="session")
def pattern():
    return transition_pattern()


@pytest.fixture(scope="session")
def pattern_image(pattern):
    return pattern.to_image()


@pytest.fixture(scope="session")
def colour_rig(head_rig):
    return ColourRig.from_dict(truth_section(head_rig, MM_PER_COUNT), MM_PER_COUNT)


@pytest.fixture(scope="session")
def head(colour_rig, pattern):
    return ColourHead(colour_rig, pattern, pitch_mm=PITCH, x_range=(-75.0, 75.0))


@pytest.fixture(scope="session")
def belt_image(head_rig, pattern_image):
    scene = HeadScene([], head_rig.fire_count_for(1000.0, MM_PER_COUNT), MM_PER_COUNT, seed=7)
    return render_shot(head_rig, scene, pattern_image, supersample=1).image, scene.fire_count


@pytest.fixture(scope="session")
def part_shots(head_rig, pattern_image):
    """One seeded random part of each kind with a random colour: (kind, parts, scene, image, truth)."""
    rng = np.random.default_rng(20261216)
    out = []
    for i, kind in enumerate(KINDS):
        parts = random_part(rng, 1000.0 + 150.0 * i, kind)
        albedo = random_albedo(rng)
        scene = part_scene(head_rig, parts, mm_per_count=MM_PER_COUNT, seed=100 + i, part_albedo=[albedo] * len(parts))
        image = render_shot(head_rig, scene, pattern_image, supersample=1).image
        out.append((kind, parts, scene, image, truth_measurements(parts)))
    return out

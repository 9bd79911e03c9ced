"""Shared fixtures for the one-shot tests: the rig, a colour table selected from rendered trials, patterns."""

import itertools

import pytest

from stripeline.edge.oneshot.colours import ColourError, ColourStats, merge_stats, sample_points, select_colours
from stripeline.edge.oneshot.model import nominal_rig
from stripeline.edge.oneshot.pattern import debruijn_pattern, paper_pattern
from stripeline.sim.oneshot_render import Plane, Scene, render_colour_trials


@pytest.fixture(scope="session")
def rig():
    return nominal_rig()


@pytest.fixture(scope="session")
def trial_stats(rig):
    """Colour trials in 6 levels per component (216 colours) seen by both cameras."""
    levels = (0, 51, 102, 153, 204, 255)
    scene = Scene([Plane((0, 0, 0), (0, 0, 1), (0.85, 0.85, 0.85))], noise=1.5, supersample=1)
    stats = []
    for cam in ("cam1", "cam2"):
        for rgb, img in render_colour_trials(rig, list(itertools.product(levels, repeat=3)), scene, cam):
            try:
                stats.append(ColourStats.from_samples(rgb, sample_points(img)))
            except ColourError:
                pass  # black: nothing lit to sample
    return stats


@pytest.fixture(scope="session")
def colours(trial_stats):
    return select_colours(merge_stats(trial_stats), count=6)


@pytest.fixture(scope="session")
def paper_pat(colours):
    return paper_pattern(colours)


@pytest.fixture(scope="session")
def db_pat(colours):
    return debruijn_pattern(colours, n=3)

"""Shared fixtures of the laser tests: one rendered scan on paper 001's geometry, reconstructed once."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # laser_stripes.py helper


@pytest.fixture(scope="session")
def paper_scan():
    """Paper 001's rig, its three cylinders plus a box and a dome, belt speed wobbling +-30 %.

    Returns (calibration dict, parts, builder, heightmap, inspected parts, map y offset of the truth).
    """
    from stripeline.edge.calibration import Calibration
    from stripeline.edge.parts.classifier import RulesClassifier
    from stripeline.edge.parts.inspect import inspect_frames
    from stripeline.edge.parts.recipe import Recipe
    from stripeline.sim.laser_scene import START_COUNT, BeltMotion, paper_calibration, paper_parts, scan_frames

    calibration = paper_calibration()
    calib = Calibration.from_dict(calibration)
    parts = paper_parts()
    motion = BeltMotion(speed_mm_s=20.0, wobble=0.3, seed=7)
    frames = ((frame, encoder) for _, encoder, frame, _ in scan_frames(calibration, parts, motion, seed=3))
    scan = inspect_frames(frames, calib, Recipe.default(), RulesClassifier(Recipe.default()))
    offset = START_COUNT * calib.mm_per_count  # the map's y includes the counts before the scan
    return calibration, parts, scan.builder, scan.heightmap, scan.parts, offset

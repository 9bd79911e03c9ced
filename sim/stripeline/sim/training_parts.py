"""Rendered training parts: random cylinders and boxes of the default classes, scanned by the real pipeline.

Parts are drawn per class from a range of true top spreads (class by top_range_mm, as the renderer's
ground truth defines it) on a fixed set of sizes. The sizes used for training and the sizes kept for
testing are disjoint on purpose, so a test shows the model works on sizes it never saw. Each scan is
rendered frame by frame (laser_render), reconstructed and inspected with the recipe exactly as
`stripeline replay` does (stripeline.edge.parts.inspect.inspect_frames), so the model learns from what the
station really measures.

`stripeline train --synthetic N` finds this module through the entry point "synthetic" of the group
`stripeline.training_parts` (sim/pyproject.toml): CLASSES, SETTINGS and rendered_parts() are what it uses.
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass, replace

import numpy as np

from stripeline.edge.calibration import Calibration
from stripeline.edge.learn.dataset import nearest_within
from stripeline.edge.learn.features import part_features
from stripeline.edge.learn.training import LabelledPart
from stripeline.edge.parts.classifier import RulesClassifier
from stripeline.edge.parts.inspect import inspect_frames
from stripeline.edge.parts.recipe import Recipe

from .laser_parts import FLAT_BELOW_MM, STEEP_FROM_MM, PartSpec
from .laser_render import RenderOptions
from .laser_scene import START_COUNT, BeltMotion, paper_calibration, scan_frames

# True top spread drawn per class for the test and bench parts: a margin round the class borders (3 and
# 15 mm), where the truth itself is a coin toss at the station's resolution.
CLASS_TOP_RANGE_MM = {"flat": (0.0, FLAT_BELOW_MM - 0.6), "low-slope": (FLAT_BELOW_MM + 0.6, STEEP_FROM_MM - 1.0),
                      "steep-slope": (STEEP_FROM_MM + 1.0, 28.0)}
CLASSES = tuple(CLASS_TOP_RANGE_MM)  # the classes rendered, in the default recipe's order
# Training parts go right up to the borders (0.1 mm short), and half of them lie within BORDER_BAND_MM
# of a border of their class: with a gap in the training spreads the learned border could sit anywhere in
# it (a steep part just above 15 mm, whose inset top_range_mm reads low, came out between two classes),
# and with few parts near a border its place is a guess from two or three of them.
TRAINING_TOP_RANGE_MM = {"flat": (0.0, FLAT_BELOW_MM - 0.1), "low-slope": (FLAT_BELOW_MM + 0.1, STEEP_FROM_MM - 0.1),
                         "steep-slope": (STEEP_FROM_MM + 0.1, 28.0)}
BORDER_BAND_MM = 1.5
BORDER_SHARE = 0.5
MAX_SLOPE_DEG = 40.0  # steeper tops turn away from a 30-degree light sheet


@dataclass(frozen=True)
class SizeSet:
    """The dimensions parts are drawn from (mm)."""

    radii: tuple[float, ...]
    heights: tuple[float, ...]
    box_sides: tuple[float, ...]


TRAINING_SIZES = SizeSet(radii=(11.0, 14.0, 18.0, 23.0), heights=(14.0, 20.0, 27.0), box_sides=(20.0, 28.0, 36.0, 44.0))
# Between the training sizes, never equal to one: what the tests check generalisation on.
UNSEEN_SIZES = SizeSet(radii=(12.5, 16.0, 20.5), heights=(17.0, 23.5), box_sides=(24.0, 32.0, 40.0))
# What fixes the training parts besides their number and the seed: `stripeline train` keys its parts
# cache on it and writes it into the model's provenance.
SETTINGS = {"sizes": asdict(TRAINING_SIZES), "top_range_mm": TRAINING_TOP_RANGE_MM, "border_share": BORDER_SHARE}


def random_part(rng: np.random.Generator, class_name: str, sizes: SizeSet, box_share: float = 0.3,
                top_ranges: dict | None = None, border_share: float = 0.0) -> PartSpec:
    """A cylinder or box whose true top spread lies in the class's range (CLASS_TOP_RANGE_MM), centred at the origin.

    border_share: the share of parts drawn within BORDER_BAND_MM of one of the class's borders with
    another class (chosen at random), the rest across the whole range.
    """
    lo, hi = (top_ranges or CLASS_TOP_RANGE_MM)[class_name]
    if border_share > 0 and rng.random() < border_share:
        # A border is an end of the range shared with another class (28 mm and 0 mm are not).
        borders = [b for b in (FLAT_BELOW_MM, STEEP_FROM_MM) if lo - 0.5 < b < hi + 0.5]
        border = float(rng.choice(borders))
        lo, hi = (max(lo, border - BORDER_BAND_MM), hi) if border > hi else (lo, min(hi, border + BORDER_BAND_MM))
    for _ in range(200):
        box = rng.random() < box_share
        slope_dir = float(rng.uniform(0, 360))
        if box:
            width, length = (float(v) for v in rng.choice(sizes.box_sides, 2))
            angle = float(rng.uniform(0, 180))
            # spread of a plane tilted towards slope_dir over a box turned by angle
            rel = math.radians(slope_dir - angle)
            reach = abs(math.cos(rel)) * width + abs(math.sin(rel)) * length
        else:
            radius = float(rng.choice(sizes.radii))
            reach = 2 * radius
        top_max = min(hi, reach * math.tan(math.radians(MAX_SLOPE_DEG)))
        if top_max < lo:
            continue
        # Flat tops: half of them truly level, the rest tilted a little (near a border: all tilted).
        level = class_name == "flat" and lo == 0.0 and rng.random() < 0.5
        top = 0.0 if level else float(rng.uniform(lo, top_max))
        heights = [h for h in sizes.heights if h - top / 2 > 3.0]
        if not heights:
            continue
        height = float(rng.choice(heights))
        slope = math.degrees(math.atan(top / reach))
        if box:
            return PartSpec("box", 0.0, 0.0, height, width_mm=width, length_mm=length, slope_deg=slope,
                            slope_dir_deg=slope_dir, angle_deg=angle)
        return PartSpec("cylinder", 0.0, 0.0, height, radius_mm=radius, slope_deg=slope, slope_dir_deg=slope_dir)
    raise ValueError(f"no {class_name} part fits the sizes {sizes}")


def lay_out(parts, rng: np.random.Generator, start_mm: float = 30.0, gap_mm: float = 20.0, spread_x_mm: float = 8.0):
    """The parts one after another along the belt, each shifted a little across it."""
    placed, y = [], start_mm
    for part in parts:
        _, _, y0, y1 = part.bounds()
        half = (y1 - y0) / 2
        placed.append(replace(part, x_mm=float(rng.uniform(-spread_x_mm, spread_x_mm)), y_mm=y + half))
        y += 2 * half + gap_mm
    return placed


def random_conditions(rng: np.random.Generator) -> tuple[BeltMotion, RenderOptions]:
    """Belt wobble, speed and sensor conditions varied from scan to scan."""
    motion = BeltMotion(speed_mm_s=float(rng.uniform(30, 45)), wobble=float(rng.uniform(0.0, 0.3)),
                        period_s=float(rng.uniform(1.0, 2.5)), seed=int(rng.integers(1 << 30)))
    options = RenderOptions(laser_dn=float(rng.uniform(150, 190)), noise_dn=float(rng.uniform(1.0, 2.2)),
                            speckle=float(rng.uniform(0.18, 0.3)), ambient_dn=float(rng.uniform(5, 12)))
    return motion, options


def scan_parts(parts, recipe: Recipe, classifier, motion: BeltMotion, options: RenderOptions, seed: int,
               calibration: dict | None = None):
    """Render a scan of `parts`, reconstruct and inspect it: [(InspectedPart, truth dict or None)].

    Every detected part is paired with the true part nearest its centroid (None if none is near: learn.dataset.nearest_within).
    """
    calibration = calibration or paper_calibration()
    calib = Calibration.from_dict(calibration)
    frames = ((frame, encoder) for _, encoder, frame, _ in scan_frames(calibration, parts, motion, options=options, seed=seed))
    inspected = inspect_frames(frames, calib, recipe, classifier).parts
    # Parts are placed by belt travel; the encoder started at START_COUNT, which the map's y includes.
    offset = START_COUNT * calib.mm_per_count
    truths = [p.truth() for p in parts]
    centres = np.array([[t["centroid_mm"][0], t["centroid_mm"][1] + offset] for t in truths])
    out = []
    for part in inspected:
        nearest = nearest_within(part.record["centroid_mm"], centres)
        out.append((part, None if nearest is None else truths[nearest]))
    return out


def rendered_parts(n_parts: int, seed: int, recipe: Recipe, sizes: SizeSet = TRAINING_SIZES,
                   classes=CLASSES, parts_per_scan: int = 6, progress: bool = True) -> list[LabelledPart]:
    """`n_parts` labelled parts, classes in turn, rendered in scans of `parts_per_scan`; fixed by the seed."""
    rng = np.random.default_rng(seed)
    rules = RulesClassifier(recipe)  # inspected with the rules, so the report can compare them
    out: list[LabelledPart] = []
    scan = 0
    while len(out) < n_parts:
        if scan > 3 * (n_parts // parts_per_scan + 1):
            raise RuntimeError(f"only {len(out)} of {n_parts} rendered parts were found by the pipeline after "
                               f"{scan} scans: check the recipe's segmentation settings")
        count = min(parts_per_scan, n_parts - len(out))
        wanted = [classes[(len(out) + i) % len(classes)] for i in range(count)]
        parts = lay_out([random_part(rng, c, sizes, top_ranges=TRAINING_TOP_RANGE_MM, border_share=BORDER_SHARE) for c in wanted], rng)
        motion, options = random_conditions(rng)
        for part, truth in scan_parts(parts, recipe, rules, motion, options, seed=int(rng.integers(1 << 30))):
            if truth is None:
                continue
            out.append(LabelledPart(part_features(part.record, part.patch, part.pitch_mm), truth["class"],
                                    f"synthetic seed {seed} scan {scan} part {part.record['id']}",
                                    part.record["class"]))
        scan += 1
        if progress:
            print(f"train: rendered {len(out)}/{n_parts} parts", file=sys.stderr, flush=True)
    return out[:n_parts]

"""The paper-001 targets on a rendered scan: heights, volumes, classes with a wobbling belt; sharp steps."""

import numpy as np
import pytest

from stripeline.edge.parts.classifier import RulesClassifier
from stripeline.edge.parts.inspect import inspect_heightmap
from stripeline.edge.parts.recipe import Recipe
from stripeline.sim.laser_parts import height_field


def _pair(paper_scan):
    _, parts, _, _, inspected, offset = paper_scan
    assert len(inspected) == len(parts), [p.record for p in inspected]
    truths = sorted((p.truth() for p in parts), key=lambda t: t["centroid_mm"][1])
    for part, truth in zip(inspected, truths):
        # the order they reached the laser, and in the same place as the truth
        assert np.hypot(part.record["centroid_mm"][0] - truth["centroid_mm"][0],
                        part.record["centroid_mm"][1] - (truth["centroid_mm"][1] + offset)) < 0.5
    return list(zip(inspected, truths))


def test_max_height_volume_and_class_with_wobbling_belt(paper_scan):
    for part, truth in _pair(paper_scan):
        r = part.record
        assert r["class"] == truth["class"], (r, truth["spec"])
        assert r["decision"] == "pass"
        assert abs(r["max_height_mm"] - truth["max_height_mm"]) <= 0.1, (r["max_height_mm"], truth)
        assert abs(r["volume_mm3"] / truth["volume_mm3"] - 1) <= 0.02, (r["volume_mm3"], truth)


def test_footprint_slope_and_mean_height(paper_scan):
    for part, truth in _pair(paper_scan):
        r = part.record
        if truth["spec"]["kind"] == "dome":
            # a dome's rim fades into the belt: the footprint stops where it is edge_mm high
            assert 0.9 < r["footprint_mm2"] / truth["footprint_mm2"] < 1.0
            continue
        assert abs(r["footprint_mm2"] / truth["footprint_mm2"] - 1) <= 0.015
        assert abs(r["slope_deg"] - truth["slope_deg"]) <= 0.2
        assert abs(r["mean_height_mm"] - truth["mean_height_mm"]) <= 0.2
        assert r["top_range_mm"] <= truth["top_range_mm"] + 0.15  # robust range: never beyond the true spread


def test_step_edges_stay_sharp(paper_scan):
    """Next to a vertical side, heights are wrong in at most one cell (one camera column) across the profile."""
    _, parts, _, heightmap, _, offset = paper_scan
    xs, ys = heightmap.xs, heightmap.ys
    truth = height_field(parts, xs[None, :], ys[:, None] - offset)
    z = heightmap.z
    seen = np.isfinite(z)
    wrong = seen & (np.abs(z - truth) > 0.5)
    # a cell is "next to a step" if the truth jumps by > 0.5 mm within one cell of it (along x or y)
    jump = np.zeros_like(wrong)
    for axis in (0, 1):
        d = np.abs(np.diff(truth, axis=axis)) > 0.5
        if axis == 0:
            jump[1:] |= d
            jump[:-1] |= d
        else:
            jump[:, 1:] |= d
            jump[:, :-1] |= d
    assert seen[truth > 0].mean() > 0.97  # the tops are seen, shadows fall on the belt
    # away from the one cell next to a step, wrong cells are rare exceptions (1 in 10,000 part cells)
    stray = (wrong & ~jump).sum()
    assert stray <= 1e-4 * (truth > 0).sum(), f"{stray} wrong cells away from any step"
    # across a side (a step along x, i.e. along the profile): at most one of its two cells is wrong
    # (sides running along y; where the outline turns along x, the frame spacing sets the error instead)
    jump_y = np.zeros_like(wrong)
    d = np.abs(np.diff(truth, axis=0)) > 0.5
    jump_y[1:] |= d
    jump_y[:-1] |= d
    step_x = (np.abs(np.diff(truth, axis=1)) > 0.5) & ~jump_y[:, 1:] & ~jump_y[:, :-1]
    both = step_x & wrong[:, 1:] & wrong[:, :-1]
    assert both.sum() <= 0.01 * step_x.sum(), f"{both.sum()} of {step_x.sum()} steps wrong on both sides"
    # and the error of wrong cells is bounded (no 5 mm smears over many columns)
    assert wrong.sum() < 0.06 * (truth > 0).sum()


def test_cut_between_encoder_counts_matches_whole_scan(paper_scan):
    _, parts, builder, _, inspected, _ = paper_scan
    target = inspected[1]
    first, last = target.record["encoder_span"]
    assert first < last
    y0 = builder.y_of_encoder(first) - 30.0
    y1 = builder.y_of_encoder(last) + 5.0
    window = builder.heightmap(y0, y1)
    again = inspect_heightmap(window, Recipe.default(), RulesClassifier(Recipe.default()), profiles=builder.profile_spans())
    match = [p for p in again if abs(p.record["centroid_mm"][1] - target.record["centroid_mm"][1]) < 0.5]
    assert len(match) == 1
    for key in ("max_height_mm", "volume_mm3", "footprint_mm2", "top_range_mm"):
        assert match[0].record[key] == pytest.approx(target.record[key], rel=1e-3)
    assert match[0].record["encoder_span"] == target.record["encoder_span"]
    assert np.isnan(match[0].patch).sum() < match[0].patch.size  # a real patch with heights


def test_encoder_places_profiles_not_frame_index(paper_scan):
    """Parts keep their true length although the belt speed changed by +-30 % during the scan."""
    for part, truth in _pair(paper_scan):
        mask = part.region.mask
        rows = np.flatnonzero(mask.any(axis=1))
        length = (rows[-1] - rows[0] + 1) * part.pitch_mm[1]
        spec = truth["spec"]
        if spec["kind"] == "cylinder":
            assert abs(length - 2 * spec["radius_mm"]) <= 0.6

"""The colour head's one shot per part against ground truth: heights, volumes, the belt frame, hit rate, reasons."""

import math

import numpy as np
import pytest

from stripeline.edge.colour.head import ColourError, ColourHead, ColourParams
from stripeline.edge.oneshot.transitions import transition_pattern
from stripeline.edge.parts.segment import SegmentParams
from stripeline.sim.colour_head import HeadScene, part_scene, render_shot, truth_heightmap


# Targets of issue 14 against the truth: max height within 0.3 mm, volume within 3 %.  A dome's rim falls to the
# belt: its outermost ring, under the segmentation's edge height and in the projector's shadow on one side, is
# not counted (the laser head's footprint loses it too): 5 % there.
VOLUME_TOL = {"box": 0.03, "cylinder": 0.03, "step": 0.03, "dome": 0.05}


def test_seeded_random_parts_measured_against_truth(head, part_shots):
    for kind, parts, scene, image, truth in part_shots:
        res = head.process(image, scene.fire_count)
        assert res.ok, (kind, res.message)
        m = res.measurements
        assert abs(m["max_height_mm"] - truth["max_height_mm"]) <= 0.3, (kind, m["max_height_mm"], truth)
        assert abs(m["volume_mm3"] / truth["volume_mm3"] - 1) <= VOLUME_TOL[kind], (kind, m["volume_mm3"], truth)
        assert abs(m["footprint_mm2"] / truth["footprint_mm2"] - 1) <= 0.06, (kind, m["footprint_mm2"], truth)
        # the centroid in the laser's map frame: where the part is on the belt
        cx = np.mean([p.x_mm for p in parts])
        cy = 0.5 * (min(p.bounds()[2] for p in parts) + max(p.bounds()[3] for p in parts))
        assert abs(m["centroid_mm"][0] - cx) < 1.0 and abs(m["centroid_mm"][1] - cy) < 1.5, (kind, m["centroid_mm"])
        assert 0.6 <= res.hit_rate <= 1.0, (kind, res.hit_rate)
        assert 0 < len(res.cloud) <= head.params.cloud_points and res.cloud.dtype == np.float32


def test_heightmap_is_on_the_laser_grid_and_matches_the_truth_cell_by_cell(head, part_shots, pitch):
    kind, parts, scene, image, truth = part_shots[0]  # the box
    res = head.process(image, scene.fire_count)
    hm = res.heightmap
    assert hm.pitch == (pitch, pitch)
    # cell centres are multiples of the pitch (scan.py's convention), inside the laser map's x range
    assert abs(hm.x0 / pitch - round(hm.x0 / pitch)) < 1e-6 and abs(hm.y0 / pitch - round(hm.y0 / pitch)) < 1e-6
    assert hm.xs[0] >= -75.0 - 1e-9 and hm.xs[-1] <= 75.0 + 1e-9
    tz = truth_heightmap(parts, hm.xs, hm.ys)
    seen = np.isfinite(hm.z)
    assert seen.mean() > 0.9
    err = np.abs(hm.z - tz)[seen]
    # away from the walls (where a cell mixes top and belt) the heights are the surface's
    from scipy import ndimage
    top = ndimage.binary_erosion(tz > 0.5, iterations=8) | ndimage.binary_erosion(tz < 0.5, iterations=8)
    inner = np.abs(hm.z - tz)[seen & top]
    assert np.sqrt(np.mean(inner ** 2)) < 0.15 and np.percentile(inner, 99) < 0.5
    assert np.mean(err > 1.0) < 0.03  # wrong cells: the walls' half-stripe, no more


def test_belt_frame_flat_belt_is_height_zero(head, belt_image):
    image, count = belt_image
    res = head.process(image, count)
    assert not res.ok and res.reason == "no_part"
    z = res.cloud[:, 2]
    assert abs(float(np.median(z))) < 0.05 and float(np.sqrt(np.mean(z ** 2))) < 0.15


def test_belt_frame_follows_the_encoder(head, head_rig, pattern_image, part_shots, mm_per_count):
    """The same part shot 60 counts earlier (3 mm further back in the image): the same map place and size."""
    kind, parts, scene, image, truth = part_shots[1]
    early = HeadScene(parts, scene.fire_count - 60, mm_per_count, part_albedo=scene.part_albedo, seed=5)
    a = head.process(image, scene.fire_count)
    b = head.process(render_shot(head_rig, early, pattern_image, supersample=1).image, early.fire_count,
                     part_y_mm=a.part_y_mm)
    assert a.ok and b.ok
    assert np.hypot(*(np.subtract(a.measurements["centroid_mm"], b.measurements["centroid_mm"]))) < 0.2
    assert abs(a.measurements["max_height_mm"] - b.measurements["max_height_mm"]) < 0.1
    # the head's axis moved on with the belt: its map y is the count's
    assert head.axis_y(scene.fire_count) - head.axis_y(early.fire_count) == pytest.approx(60 * mm_per_count)


def test_covered_lens_and_failed_flash_are_named(head, head_rig, pattern_image, part_shots, mm_per_count):
    kind, parts, scene, image, truth = part_shots[0]
    lens = HeadScene(parts, scene.fire_count, mm_per_count, covered="lens", seed=1)
    res = head.process(render_shot(head_rig, lens, pattern_image).image, scene.fire_count)
    assert not res.ok and res.reason == "covered" and "covered" in res.message and res.measurements is None
    flash = HeadScene(parts, scene.fire_count, mm_per_count, covered="flash", ambient=0.25, seed=2)
    res = head.process(render_shot(head_rig, flash, pattern_image, supersample=1).image, scene.fire_count)
    assert not res.ok and res.reason == "no_pattern" and "projector" in res.message


def test_a_part_outside_the_window_is_no_part(head, part_shots):
    kind, parts, scene, image, truth = part_shots[2]
    res = head.process(image, scene.fire_count, part_y_mm=head.axis_y(scene.fire_count) + 500.0)
    assert not res.ok and res.reason == "no_part"


def test_segmentation_threshold_is_the_recipes(head, part_shots):
    kind, parts, scene, image, truth = part_shots[0]
    res = head.process(image, scene.fire_count, segmentation=SegmentParams(threshold_mm=truth["max_height_mm"] + 5,
                                                                            edge_mm=0.25))
    assert not res.ok and res.reason == "no_part"


@pytest.mark.parametrize("image, message", [
    (np.zeros((480, 640), np.uint8), "8-bit RGB"),
    (np.zeros((480, 640, 3), np.uint16), "8-bit RGB"),
    (np.zeros((240, 320, 3), np.uint8), "320x240 px"),
    ([[0]], "numpy array"),
])
def test_bad_images_are_refused(head, image, message):
    with pytest.raises(ColourError, match=message):
        head.process(image, 1000)


@pytest.mark.parametrize("count", [1.5, True, "12", 2**63])
def test_bad_counts_are_refused(head, count):
    with pytest.raises(ColourError, match="count"):
        head.process(np.zeros((480, 640, 3), np.uint8), count)


def test_bad_settings_are_refused(colour_rig, pattern):
    with pytest.raises(ColourError, match="pitch_mm"):
        ColourHead(colour_rig, pattern, pitch_mm=float("nan"))
    with pytest.raises(ColourError, match="x_range"):
        ColourHead(colour_rig, pattern, pitch_mm=0.2, x_range=(10, -10))
    with pytest.raises(ColourError, match="none of the laser"):
        ColourHead(colour_rig, pattern, pitch_mm=0.2, x_range=(500, 600))
    with pytest.raises(ColourError, match="projector"):
        ColourHead(colour_rig, transition_pattern(proj_width=800, proj_height=600), pitch_mm=0.2)
    with pytest.raises(ColourError, match="window_mm"):
        ColourHead(colour_rig, pattern, pitch_mm=0.2, params=ColourParams(window_mm=math.inf))
    with pytest.raises(ColourError, match="ColourRig"):
        ColourHead({"rotation": 1}, pattern, pitch_mm=0.2)
    with pytest.raises(ColourError, match="part_y_mm"):
        ColourHead(colour_rig, pattern, pitch_mm=0.2).process(np.zeros((480, 640, 3), np.uint8), 5, part_y_mm=math.nan)

"""The renderer's own truth: stripes land where the geometry says, and the pipeline inverts them."""

import warnings

import numpy as np
import pytest
from scipy import ndimage

from stripeline.edge.calibration import Calibration
from stripeline.edge.laser import BeltMap, ScanBuilder, Triangulator, extract_peaks
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_render import LaserRenderer, RenderOptions
from stripeline.sim.laser_scene import paper_calibration


@pytest.fixture(scope="module")
def calib():
    return Calibration.from_dict(paper_calibration())


def test_belt_map_round_trip(calib):
    belt_map = BeltMap(calib)
    pts = np.random.default_rng(0).uniform([-50, 0, 0], [50, 300, 40], (200, 3))
    for encoder in (0.0, 1234.5):
        back = belt_map.to_map(belt_map.from_map(pts, encoder), encoder)
        assert np.abs(back - pts).max() < 1e-9
    # a belt point at map y = Y is under the laser line (x = 0) when encoder * mm_per_count = Y
    y = 100.0
    cam = belt_map.from_map(np.array([[0.0, y, 0.0]]), y / calib.mm_per_count)
    assert abs(calib.laser_plane.signed_distance(cam)[0]) < 1e-6


def test_noise_free_frame_matches_its_truth_and_triangulates_back(calib):
    part = PartSpec("box", x_mm=0.0, y_mm=40.0, width_mm=30.0, length_mm=40.0, height_mm=12.0)
    renderer = LaserRenderer(calib, RenderOptions(speckle=0.0, noise_dn=0.0, shot_gain=0.0))
    frame, truth_rows = renderer.render_with_truth(40.0, [part], noise=False)
    position, _ = extract_peaks(frame)
    both = np.isfinite(position) & np.isfinite(truth_rows)
    assert both.sum() > 600
    assert np.abs(position[both] - truth_rows[both]).max() < 0.05
    points = Triangulator(calib).map_points(position, 40.0 / calib.mm_per_count)
    ok = np.isfinite(points[:, 2])
    on_top = ok & (np.abs(points[:, 0]) < 13)
    on_belt = ok & (np.abs(points[:, 0]) > 20)
    assert np.abs(points[on_top, 2] - 12.0).max() < 0.02
    assert np.abs(points[on_belt, 2]).max() < 0.02


def test_laser_shadow_and_occlusion_leave_gaps(calib):
    """Beside and behind a tall part some belt is unlit or hidden: the profile has holes there, not heights."""
    part = PartSpec("cylinder", x_mm=0.0, y_mm=30.0, radius_mm=15.0, height_mm=30.0)
    renderer = LaserRenderer(calib)
    # the sheet leans: it crosses the top's centre line some way from where it meets the belt
    position = max(np.arange(0.0, 80.0, 2.0), key=lambda b: (np.abs(renderer.trace(b, [part])[0][:, 2] - 30) < 1e-6).sum())
    points, _, _ = renderer.trace(position, [part])
    lit_top = np.abs(points[:, 2] - 30.0) < 1e-6
    assert lit_top.sum() > 100
    # no lit point inside the part's footprint below its top (the sheet cannot reach under it)
    inside = np.hypot(points[:, 0], points[:, 1] - 30.0) < 14.9
    assert np.all(points[inside, 2] > 29.9)
    # the sheet on the belt is broken where the part shadows it
    belt = points[np.abs(points[:, 2]) < 1e-6]
    gaps = np.diff(np.sort(belt[:, 0]))
    assert gaps.max() > 25.0


def test_builder_refuses_frames_of_another_size(calib):
    builder = ScanBuilder(calib)
    with pytest.raises(ValueError, match="image_size"):
        builder.add_frame(np.zeros((240, 376), np.uint8), 0)
    with pytest.raises(ValueError, match="add frames"):
        builder.heightmap()


def test_dark_frames_keep_the_noise_and_the_stripe(calib):
    """RenderOptions.dark_frames (the live camera's cheap frames): the pixels no light reaches carry the read noise
    a fresh frame has, each dark frame comes back once a round (never twice running), and the stripe's pixels are
    drawn afresh: the peaks of pooled and fresh frames agree to within their noise."""
    part = PartSpec("box", x_mm=0.0, y_mm=40.0, width_mm=30.0, length_mm=40.0, height_mm=12.0)
    options = RenderOptions(noise_dn=2.5)
    fresh_renderer = LaserRenderer(calib, options)
    pooled_renderer = LaserRenderer(calib, RenderOptions(noise_dn=2.5, dark_frames=6))
    rng_f, rng_p = np.random.default_rng(1), np.random.default_rng(2)
    clean = LaserRenderer(calib, RenderOptions(speckle=0.0, noise_dn=0.0, shot_gain=0.0)).render(40.0, [part], noise=False)
    # no light reaches these: 8 rows or more from any pixel the noise-free stripe raises (its tails are drawn fresh)
    dark = ~ndimage.binary_dilation(clean > np.rint(fresh_renderer.background), np.ones((17, 1), bool))
    pooled = [pooled_renderer.render(40.0, [part], rng_p) for _ in range(12)]
    fresh = [fresh_renderer.render(40.0, [part], rng_f) for _ in range(3)]
    for frame in pooled[:3]:
        residual = frame[dark].astype(np.float64) - fresh_renderer.background[dark]
        assert abs(residual.mean()) < 0.05 and abs(residual.std() - 2.5) < 0.1
    # two rounds of 6: each dark frame once a round, none twice in a row
    keys = [hash(f[dark].tobytes()) for f in pooled]
    assert sorted(keys[:6]) == sorted(keys[6:]) and len(set(keys[:6])) == 6
    assert all(a != b for a, b in zip(keys, keys[1:]))
    # ... also across many rounds' boundaries (a fresh order whose first is the last one's last is turned round)
    two = LaserRenderer(calib, RenderOptions(noise_dn=2.5, dark_frames=2))
    rng_2 = np.random.default_rng(5)
    keys = [hash(two.render(40.0, [part], rng_2)[dark].tobytes()) for _ in range(40)]
    assert len(set(keys)) == 2 and all(a != b for a, b in zip(keys, keys[1:]))
    # the stripe's own pixels are fresh each frame, and lie where the fresh renderer puts them
    lit = ~dark
    assert not np.array_equal(pooled[0][lit], pooled[6][lit]) or not lit.any()
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # columns the stripe never reaches: all NaN
        p_pool = np.nanmedian([extract_peaks(f)[0] for f in pooled], axis=0)
        p_fresh = np.nanmedian([extract_peaks(f)[0] for f in fresh], axis=0)
    both = np.isfinite(p_pool) & np.isfinite(p_fresh)
    assert both.sum() > 600
    assert np.median(np.abs(p_pool[both] - p_fresh[both])) < 0.05
    # and render_with_truth (every test's frames) is untouched by the option's existence
    a = fresh_renderer.render_with_truth(40.0, [part], np.random.default_rng(3))[0]
    b = LaserRenderer(calib, options).render(40.0, [part], np.random.default_rng(3))
    assert np.array_equal(a, b)

"""The join/step rule (laser/join.py), the noise-adaptive peak acceptance and the fitted-top measurements.

Geometry facts first (chords a surface can or cannot be), then scans on the project's renderer at the
harsh settings of issue 10 (45 mm/s +-30 %, sigma 2.5 DN, ambient 12 DN, sheet at 40 deg, tops tilted
towards the light), checked against the renderer's analytic truth.
"""

import math

import numpy as np
import pytest
from scipy import ndimage

from stripeline.edge.calibration import Calibration
from stripeline.edge.laser.join import chord_joins, step_split
from stripeline.edge.laser.peaks import PeakExtractor, PeakParams, continuity_filter, frame_noise
from stripeline.edge.parts.classifier import RulesClassifier
from stripeline.edge.parts.inspect import inspect_frames
from stripeline.edge.parts.measure import fit_plane, measure
from stripeline.edge.parts.recipe import Recipe
from stripeline.edge.parts.segment import segment
from stripeline.edge.laser.scan import HeightMap
from stripeline.sim.laser_parts import PartSpec, height_field
from stripeline.sim.laser_render import RenderOptions
from stripeline.sim.laser_scene import START_COUNT, BeltMotion, paper_calibration, scan_frames

S = math.tan(math.radians(40))  # the sheet: y = Y + s z
CAMERA = (0.06, 1.0)  # towards the camera: nearly straight up


def _joins(dy, dz):
    return bool(chord_joins(dy, dz, *CAMERA, sheet_s=S, min_incidence_deg=10.0, noise_z=0.02))


@pytest.mark.parametrize("alpha", [0.0, 20.0, 35.0])
def test_a_top_facing_the_light_is_one_surface_however_far_the_frames_land(alpha):
    """Consecutive frames' samples on a top tilted by alpha towards the light: the sweep 1/(1 - s tan alpha)."""
    sweep = 2.0  # mm of belt between two frames (60 mm/s, 30 fps): at 35 deg the samples land 4.8 mm apart
    t = math.tan(math.radians(alpha))
    dy = sweep / (1 - S * t)
    assert dy >= sweep * (2.3 if alpha == 35 else 1.0)
    assert _joins(dy, dy * t)
    # tilted away from the light it is swept slower, and stays one surface
    dy_away = sweep / (1 + S * t)
    assert _joins(dy_away, -dy_away * t)


@pytest.mark.parametrize("height", [2.0, 10.0, 40.0])
def test_laser_shadow_occlusion_and_walls_are_steps(height):
    sweep = 0.5
    # belt, then (past the shadow the part casts along the sheet) the top: the chord lies along the sheet
    assert not _joins(sweep + S * height, height)
    # a camera occlusion: from the rim down the camera's ray to the belt it hid
    assert not _joins(CAMERA[0] * height, -height)
    # a vertical wall
    assert not _joins(0.0, -height)
    # noise: a height change below noise_z never makes a step
    assert _joins(0.0, 0.015)


def test_a_step_is_split_where_the_next_frame_proves_air():
    """The top's rim lies between the next sheet's reach and the top's first sample: the split is half way."""
    sweep, height = 0.5, 20.0
    y_belt = 100.0  # the last belt sample, its sheet at Y = 100
    y_top = y_belt + sweep + S * height  # the first top sample, one frame later
    split = float(step_split(y_belt, 0.0, y_top, height, sheet_s=S))
    assert split == pytest.approx(y_top - sweep / 2)
    # a top sloping down towards the shadow reaches further back, by its sweep factor
    m = 0.5
    sloped = float(step_split(y_belt, 0.0, y_top, height, sheet_s=S, slope_high=m))
    assert sloped == pytest.approx(y_top - sweep / (1 - S * m) / 2)
    # two frames apart (one saw nothing here): the sheets taken evenly spaced
    assert float(step_split(y_belt, 0.0, y_top + sweep, height, sheet_s=S, frames_apart=2)) == pytest.approx(y_top + sweep / 2)


def _noise_frame(seed, sigma=2.5, ambient=12.0, fixed=3.0, shape=(480, 752)):
    rng = np.random.default_rng(seed)
    h, w = shape
    ramp = ambient * (0.6 + 0.8 * np.arange(w)[None, :] / w)  # a lamp to one side
    columns = rng.normal(0.0, fixed, (1, w))  # column fixed-pattern noise
    image = ramp + columns + rng.normal(0.0, sigma, shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def test_frame_noise_is_measured_on_the_frame():
    for sigma in (0.8, 2.5, 4.0):
        frames = np.stack([_noise_frame(s, sigma=sigma) for s in range(3)])
        got = frame_noise(frames)
        assert np.all(np.abs(got - sigma) < 0.12 * sigma + 0.15), (sigma, got)
    # 16-bit frames: the same noise in their units
    frames16 = np.stack([_noise_frame(9, sigma=2.5)]).astype(np.uint16) * 257
    assert abs(frame_noise(frames16)[0] / 257 - 2.5) < 0.4


def test_noise_alone_gives_no_points_where_a_fixed_level_gave_many():
    """Laser shadow: a dark frame of camera noise (sigma 2.5, ambient 12, fixed pattern) has no stripe."""
    frames = np.stack([_noise_frame(s) for s in range(6)])
    for backend in ("native", "numpy"):
        extractor = PeakExtractor(frames.shape[1:], backend=backend)
        position, quality = continuity_filter(*extractor.batch(frames))
        assert np.isfinite(position).mean() < 0.002, backend
    # at sigma 4 the frame's own noise sets the level (24 DN): a fixed 12 DN took noise for stripes
    loud = np.stack([_noise_frame(s, sigma=4.0) for s in range(3)])
    assert np.isfinite(continuity_filter(*PeakExtractor(loud.shape[1:]).batch(loud))[0]).mean() < 0.002
    # the level follows the noise: snr x sigma
    extractor = PeakExtractor(loud.shape[1:])
    assert np.all(np.abs(extractor.levels(loud) - 6.0 * 4.0) < 3.0)


def test_isolated_detections_are_dropped_and_runs_kept():
    position = np.full((1, 40), np.nan, np.float32)
    position[0, 5:25] = 200.0 + 0.4 * np.arange(20)  # a stripe on a sloping surface
    position[0, 30] = 50.0  # a lone noise peak
    position[0, 33:35] = [300.0, 120.0]  # two neighbours, far apart in row
    quality = np.where(np.isfinite(position), 1.0, 0.0).astype(np.float32)
    kept, q = continuity_filter(position, quality, min_run=3)
    assert np.isfinite(kept[0, 5:25]).all() and not np.isfinite(kept[0, 25:]).any()
    assert (q[0, 30:] == 0).all()


def test_noisy_frames_agree_between_c_and_numpy():
    frames = np.stack([_noise_frame(s) for s in range(2)])
    frames[:, 200:204, 100:400] = 180  # a stripe over the noise
    c = PeakExtractor(frames.shape[1:], backend="native").batch(frames)
    n = PeakExtractor(frames.shape[1:], backend="numpy").batch(frames)
    np.testing.assert_array_equal(np.isnan(c[0]), np.isnan(n[0]))
    np.testing.assert_allclose(c[0], n[0], atol=2e-4, equal_nan=True)
    np.testing.assert_allclose(c[1], n[1], atol=2e-4)


def test_robust_plane_ignores_stray_cells():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-10, 10, (2, 400))
    z = 5.0 + 0.3 * x - 0.2 * y + rng.normal(0, 0.02, 400)
    z[:20] += 4.0  # stray cells (a blended rim, a reflection)
    coef, inliers, rms, cov = fit_plane(x, y, z)
    assert coef[1] == pytest.approx(0.3, abs=0.005) and coef[2] == pytest.approx(-0.2, abs=0.005)
    assert 0.93 < inliers < 0.96 and rms < 0.03 and np.all(np.sqrt(np.diag(cov)) < 0.01)


def test_planar_top_is_measured_at_its_true_rim():
    """An ideal map of a cylinder with a 30 deg top: max height and top range are the plane's at the rim."""
    part = PartSpec("cylinder", x_mm=0.0, y_mm=0.0, radius_mm=15.0, height_mm=12.0, slope_deg=30.0, slope_dir_deg=35.0)
    pitch = 0.21
    xs = np.arange(-20, 20, pitch)
    z = height_field([part], xs[None, :], xs[:, None]).astype(np.float32)
    hm = HeightMap(z, float(xs[0]), float(xs[0]), (pitch, pitch))
    [region] = segment(hm, Recipe.default().segmentation)
    m = measure(hm, region)
    truth = part.truth()
    assert m["top_model"] == "plane"
    assert abs(m["max_height_mm"] - truth["max_height_mm"]) < 0.05
    assert abs(m["top_range_mm"] - truth["top_range_mm"]) < 0.1
    assert 0 < m["max_height_sd_mm"] < 0.1 and 0 < m["top_range_sd_mm"] < 0.15
    dome = PartSpec("dome", x_mm=0.0, y_mm=0.0, radius_mm=15.0, height_mm=8.0)
    zd = height_field([dome], xs[None, :], xs[:, None]).astype(np.float32)
    hd = HeightMap(zd, float(xs[0]), float(xs[0]), (pitch, pitch))
    md = measure(hd, segment(hd, Recipe.default().segmentation)[0])
    assert md["top_model"] == "robust" and abs(md["max_height_mm"] - 8.0) < 0.05


@pytest.fixture(scope="module")
def harsh_scan():
    """Issue 10's harsh settings on the project's renderer: two tilted cylinders, one facing the light."""
    calibration = paper_calibration(triangulation_deg=40.0)
    calib = Calibration.from_dict(calibration)
    parts = [PartSpec("cylinder", x_mm=0.0, y_mm=40.0, radius_mm=17.0, height_mm=16.0, slope_deg=32.0, slope_dir_deg=90.0),
             PartSpec("cylinder", x_mm=6.0, y_mm=85.0, radius_mm=15.0, height_mm=10.0, slope_deg=14.0, slope_dir_deg=135.0)]
    options = RenderOptions(noise_dn=2.5, ambient_dn=12.0)
    motion = BeltMotion(speed_mm_s=45.0, wobble=0.3, seed=4)
    frames = ((f, e) for _, e, f, _ in scan_frames(calibration, parts, motion, options=options, seed=4, length_mm=115.0))
    recipe = Recipe.default()
    scan = inspect_frames(frames, calib, recipe, RulesClassifier(recipe))
    return parts, scan, START_COUNT * calib.mm_per_count


def test_harsh_scan_parts_within_the_issue_targets(harsh_scan):
    parts, scan, offset = harsh_scan
    assert len(scan.parts) == len(parts)
    truths = sorted((p.truth() for p in parts), key=lambda t: t["centroid_mm"][1])
    for part, truth in zip(scan.parts, truths):
        r = part.record
        assert r["class"] == truth["class"]
        assert abs(r["max_height_mm"] - truth["max_height_mm"]) <= 0.15, (r["max_height_mm"], truth["max_height_mm"])
        assert abs(r["volume_mm3"] / truth["volume_mm3"] - 1) <= 0.03, (r["volume_mm3"], truth["volume_mm3"])
        assert abs(r["footprint_mm2"] / truth["footprint_mm2"] - 1) <= 0.03
        assert abs(r["top_range_mm"] - truth["top_range_mm"]) <= 0.3, (r["top_range_mm"], truth["top_range_mm"])
        assert part.fit["top_model"] == "plane"


def test_harsh_scan_tops_are_whole_and_nothing_stands_above_the_truth(harsh_scan):
    parts, scan, offset = harsh_scan
    hm = scan.heightmap
    truth = height_field(parts, hm.xs[None, :], hm.ys[:, None] - offset)
    # the top facing the light is swept twice as fast as the belt: still seen whole (no stripes of NaN)
    # inside its rim (the last frame's sweep before a wall the camera cannot see is unknown)
    on_top = truth > 1.0
    inner = ndimage.binary_erosion(on_top, iterations=5)  # 1 mm in
    assert np.isfinite(hm.z[inner]).mean() > 0.999
    # no cell more than 1 mm above the true surface outside the step band (one cell, plus one frame's
    # sweep along y where a step's place is known to half a frame)
    band = np.zeros_like(on_top)
    for axis, reach in ((0, 4), (1, 1)):
        d = np.abs(np.diff(truth, axis=axis)) > 0.5
        for k in range(reach):
            if axis == 0:
                band[1 + k:] |= d[:len(d) - k]
                band[:-1 - k] |= d[k:]
            else:
                band[:, 1 + k:] |= d[:, :d.shape[1] - k]
                band[:, :-1 - k] |= d[:, k:]
    above = np.isfinite(hm.z) & (hm.z > truth + 1.0) & ~band
    assert above.sum() == 0, np.argwhere(above)[:10]

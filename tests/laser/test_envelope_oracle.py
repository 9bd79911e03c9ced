"""The envelope oracle (stripeline.sim.envelope) against analytic facts, before any pipeline is tested with it.

Every check here uses its own few lines of geometry (cv2.undistortPointsIter and a ray-plane
intersection, closed-form triangulation, slab tests), not the pipeline's and not the renderer's internals.
"""

import json
import math

import cv2
import numpy as np
import pytest

from stripeline.sim.envelope import EnvelopePart, EnvelopeScene, random_scene, render_scan
from stripeline.sim.envelope.render import Renderer, belt_travel
from stripeline.sim.envelope.scene import MM_PER_COUNT, RIM_MM, class_borders


def scene_with(*parts, **rig) -> EnvelopeScene:
    """A quiet scene (no noise) around the given parts."""
    settings = dict(seed=1, parts=list(parts), noise_dn=0.0, ambient_dn=0.0, fpn_dn=0.0, speckle=0.01,
                    start_mm=0.0, end_mm=10.0, laser_dn=100.0 / 0.1)
    settings.update(rig)
    return EnvelopeScene(**settings)


def column_peaks(img: np.ndarray, min_level: float = 5.0, half: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """(columns, sub-pixel rows) of each column's brightest stripe (centre of gravity round the maximum)."""
    h, w = img.shape
    cols = np.arange(w)
    top = img.argmax(axis=0)
    rows = np.clip(top[None, :] + np.arange(-half, half + 1)[:, None], 0, h - 1)
    vals = img[rows, cols[None, :]].astype(np.float64)
    v = (vals * rows).sum(axis=0) / np.maximum(vals.sum(axis=0), 1e-12)
    ok = img.max(axis=0) > min_level
    return cols[ok], v[ok]


def triangulate(calibration: dict, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Pixels -> camera-frame points on the laser plane (own code: OpenCV's inverse lens model, ray-plane)."""
    k = np.array(calibration["camera_matrix"])
    dist = np.array(calibration["dist_coeffs"])
    pix = np.column_stack([cols, rows]).astype(np.float64).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)
    xy = cv2.undistortPointsIter(pix, k, dist, None, None, crit).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))])
    n = np.array(calibration["laser_plane"]["normal"])
    d = calibration["laser_plane"]["d"]
    return rays * (d / (rays @ n))[:, None]


def away_from_edges(scene: EnvelopeScene, x: np.ndarray, y: np.ndarray, reach: float = 1.0) -> np.ndarray:
    """Points whose true height is smooth within `reach` mm (no wall or rim nearby)."""
    ok = np.ones(len(x), dtype=bool)
    here = scene.height(x, y)
    for dx, dy in ((reach, 0), (-reach, 0), (0, reach), (0, -reach)):
        there = scene.height(x + dx, y + dy)
        ok &= np.abs(there - here) < 1.5 * reach  # a 35 deg top changes 0.7 mm per mm; a wall far more
        ok &= (there > 0) == (here > 0)
    return ok


# ---- the image: back-projection, closed form, shadows ---------------------------------------

@pytest.mark.parametrize("seed", [3, 11, 26])
def test_rendered_stripe_back_projects_onto_the_true_surface(seed):
    """A random scene's stripe, triangulated here and placed by the true travel, lies on the analytic surface."""
    scene = random_scene(seed)
    renderer = Renderer(scene)
    calibration = renderer.rig.calibration(scene)
    from stripeline.sim.envelope.render import EnvelopeScan
    scan = EnvelopeScan(scene, [], [], np.zeros(0), calibration, {}, renderer.rig)
    errors, on_parts = [], 0
    for travel in np.linspace(scene.start_mm, scene.end_mm, 12):
        cols, rows = column_peaks(renderer.stripe(float(travel)))
        pts = triangulate(calibration, cols, rows)
        part = scan.camera_to_part(pts, travel / scene.mm_per_count)  # fractional count: the exact travel
        smooth = away_from_edges(scene, part[:, 0], part[:, 1])
        truth = scan.height_above_belt(pts[smooth], travel / scene.mm_per_count)
        errors.append(part[smooth, 2] - truth)
        on_parts += int((truth > 1.0).sum())
    err = np.abs(np.concatenate(errors))
    assert on_parts > 50, "the sampled frames should see the parts' tops"
    assert np.median(err) < 0.01, f"median back-projection error {np.median(err):.4f} mm"
    assert np.percentile(err, 95) < 0.05, f"95th percentile {np.percentile(err, 95):.4f} mm"


def test_flat_box_stripe_row_matches_closed_form_triangulation():
    """Untilted camera, no distortion: the stripe's row on a flat top at height h is cy - f (Y - Cy) / (H - h), Y = -h tan(theta)."""
    h_top = 23.0
    box = EnvelopePart("box", x_mm=0.0, y_mm=30.0, width_mm=50.0, length_mm=60.0, height_mm=h_top, albedo=0.1)
    scene = scene_with(box, camera_tilt_deg=(0.0, 0.0, 0.0), dist_coeffs=(0, 0, 0, 0, 0), principal_offset_px=(0.0, 0.0))
    renderer = Renderer(scene)
    k = renderer.rig.camera_matrix
    f, cy = k[1, 1], k[1, 2]
    theta = math.radians(scene.sheet_deg)
    big_h, c_y = scene.camera_height_mm, scene.camera_y_mm
    img = renderer.stripe(30.0)  # the box (y 0..60 in P) straddles the sheet
    cols, rows = column_peaks(img)
    x_of_col = (cols - k[0, 2]) / k[0, 0]  # normalised x; times the depth gives mm
    for height, depth, name in ((h_top, big_h - h_top, "top"), (0.0, big_h, "belt")):
        y_world = -height * math.tan(theta)
        expected = cy - f * (y_world - c_y) / depth
        x_mm = x_of_col * depth
        on = (np.abs(x_mm) < 20) if name == "top" else (np.abs(x_mm) > 35) & (np.abs(x_mm) < 70)
        assert on.sum() > 50, name
        got = rows[on]
        # the fan's discrete rays mix the sub-sheets a little differently column to column: +-0.1 px at most
        assert abs(np.mean(got) - expected) < 0.01, f"{name}: mean row {np.mean(got):.4f}, closed form {expected:.4f}"
        assert np.max(np.abs(got - expected)) < 0.1, f"{name}: rows {got.min():.3f}..{got.max():.3f}, closed form {expected:.3f}"


def _segment_meets_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    t0, t1 = np.zeros(len(a)), np.ones(len(a))
    d = b - a
    for i in range(3):
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = (lo[i] - a[:, i]) / d[:, i], (hi[i] - a[:, i]) / d[:, i]
        t0 = np.maximum(t0, np.fmin(ta, tb))
        t1 = np.minimum(t1, np.fmax(ta, tb))
    return t0 < t1


def test_laser_shadow_where_geometry_says():
    """Belt points of the sheet are dark exactly where the box stands between them and the source (or the camera)."""
    box = EnvelopePart("box", x_mm=10.0, y_mm=30.0, width_mm=30.0, length_mm=20.0, height_mm=40.0, albedo=0.1)
    scene = scene_with(box, camera_tilt_deg=(0.0, 0.0, 0.0), dist_coeffs=(0, 0, 0, 0, 0))
    renderer = Renderer(scene)
    rig = renderer.rig
    checked = {"shadow": 0, "lit": 0}
    for travel in (22.0, 36.0, 44.0, 52.0):
        img = renderer.stripe(travel)
        lo = np.array([-5.0, 20.0 - travel, 0.0])  # the box in the world at this travel
        hi = np.array([25.0, 40.0 - travel, 40.0])
        x = np.linspace(-60, 60, 2401)
        foot = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
        shadow = _segment_meets_box(np.broadcast_to(rig.source, foot.shape), foot, lo, hi)
        occluded = _segment_meets_box(foot, np.broadcast_to(rig.centre, foot.shape), lo, hi)
        inside = (x >= lo[0]) & (x <= hi[0]) & (0 >= lo[1]) & (0 <= hi[1])
        # keep clear of the transitions (the sheet's thickness and the blur)
        state = shadow | occluded | inside
        steady = np.ones_like(state)
        for s in (-40, 40):
            steady &= np.roll(state, s) == state
        pix = rig.project(foot)
        u, v = np.rint(pix[:, 0]).astype(int), np.rint(pix[:, 1]).astype(int)
        seen = steady & ~inside & (u >= 2) & (u < 750) & (v >= 0) & (v < 480)
        level = img[v[seen], u[seen]]
        peak = np.median(img[v[seen & ~state], u[seen & ~state]])
        dark = (shadow | occluded)[seen]
        assert np.all(level[dark] < 0.02 * peak), f"travel {travel}: lit where the box hides the belt"
        assert np.all(level[~dark] > 0.3 * peak), f"travel {travel}: dark where the belt is in plain view"
        checked["shadow"] += int(dark.sum())
        checked["lit"] += int((~dark).sum())
    assert all(v > 200 for v in checked.values()), checked


def _front_face(travel: float, y0: float = 20.0, theta_deg: float = 40.0):
    """World points where the sheet meets the front face (y = y0 - travel) of the box below, and that face's y."""
    y_face = y0 - travel
    z = -y_face / math.tan(math.radians(theta_deg))
    x = np.linspace(-3.0, 23.0, 200)
    return np.column_stack([x, np.full_like(x, y_face), np.full_like(x, z)]), y_face


def test_camera_occlusion_and_lambert_view_factor_where_geometry_says():
    """The sheet lights the box's front face (facing the light) all the way up; the camera sees that face only while
    the face lies on its side of it (face y > camera y), else the lit line is hidden behind the box. Seen, the face
    is nearly edge-on: its line's brightness follows the cosine of the view angle (Lambert)."""
    box = EnvelopePart("box", x_mm=10.0, y_mm=30.0, width_mm=30.0, length_mm=20.0, height_mm=40.0, albedo=0.1)
    scene = scene_with(box, camera_tilt_deg=(0.0, 0.0, 0.0), dist_coeffs=(0, 0, 0, 0, 0))
    renderer = Renderer(scene)
    belt_peak = float(np.median(renderer.stripe(0.0)[:, 300:450].max(axis=0)))
    seen, hidden = [], 0
    for travel in (30.0, 36.0, 42.0, 48.0, 52.0):
        pts, y_face = _front_face(travel)
        assert 0 < pts[0, 2] < 40
        pix = renderer.rig.project(pts)
        img = renderer.stripe(travel)
        u, v = np.rint(pix[:, 0]).astype(int), np.rint(pix[:, 1]).astype(int)
        level = img[v, u]
        to_camera = renderer.rig.centre - pts[len(pts) // 2]
        cos_view = -to_camera[1] / np.linalg.norm(to_camera)  # the face's normal is -y
        if y_face > scene.camera_y_mm + 1.0:
            assert np.median(level) > 0.005 * belt_peak, f"travel {travel}: the face is in view but dark"
            seen.append((float(np.median(level)), cos_view))
        elif y_face < scene.camera_y_mm - 1.0:
            assert np.all(level < 1e-3 * belt_peak), f"travel {travel}: the face is turned away but lit"
            hidden += 1
    assert len(seen) >= 2 and hidden >= 2
    ratios = [lv / c for lv, c in seen]
    assert max(ratios) / min(ratios) < 1.1, f"brightness / cos(view) should be constant: {ratios}"


@pytest.mark.parametrize("alpha_deg, azimuth_deg, towards", [(30.0, 270.0, True), (20.0, 270.0, True), (30.0, 90.0, False)])
def test_stripe_sweeps_tilted_tops_at_the_geometric_rate(alpha_deg, azimuth_deg, towards):
    """On a top rising towards the light by alpha, the lit line moves 1/(1 - tan(theta) tan(alpha)) times the belt's travel."""
    cyl = EnvelopePart("cylinder", x_mm=0.0, y_mm=40.0, radius_mm=25.0, height_mm=30.0, tilt_deg=alpha_deg,
                       azimuth_deg=azimuth_deg, albedo=0.1)
    scene = scene_with(cyl)
    renderer = Renderer(scene)
    calibration = renderer.rig.calibration(scene)
    from stripeline.sim.envelope.render import EnvelopeScan
    scan = EnvelopeScan(scene, [], [], np.zeros(0), calibration, {}, renderer.rig)
    ys = []
    theta = math.radians(scene.sheet_deg)
    # travels at which the lit line crosses the top's centre region (y_P = s - tan(theta) z)
    s_mid = 40.0 + math.tan(theta) * 30.0
    travels = [s_mid - 2.0, s_mid + 2.0]
    for travel in travels:
        cols, rows = column_peaks(renderer.stripe(travel))
        pts = triangulate(calibration, cols, rows)
        part = scan.camera_to_part(pts, travel / scene.mm_per_count)
        near = np.abs(part[:, 0]) < 3.0
        assert near.sum() > 10
        ys.append(np.median(part[near, 1]))
    rate = (ys[1] - ys[0]) / (travels[1] - travels[0])
    sign = -1.0 if towards else 1.0
    expected = 1.0 / (1.0 + sign * math.tan(theta) * math.tan(math.radians(alpha_deg)))
    assert rate == pytest.approx(expected, rel=0.01), f"sweep rate {rate:.4f}, geometry {expected:.4f}"


def test_specular_part_throws_a_second_stripe():
    """A shiny box's front face mirrors the sheet down onto the belt in front of it: a second line where the mirror says."""
    part = dict(kind="box", x_mm=10.0, y_mm=30.0, width_mm=30.0, length_mm=20.0, height_mm=40.0, albedo=0.1)
    travel = 36.0
    dull = Renderer(scene_with(EnvelopePart(**part))).stripe(travel)
    shiny_renderer = Renderer(scene_with(EnvelopePart(**part, specular=0.5)))
    shiny = shiny_renderer.stripe(travel)
    # where it lands: the face's lit line mirrored in the face plane, followed down to the belt
    pts, y_face = _front_face(travel)
    th = math.radians(40.0)
    down = np.array([0.0, -math.sin(th), -math.cos(th)])  # the incoming ray (0, sin, -cos) mirrored in y
    hit = pts + (pts[:, 2] / math.cos(th))[:, None] * down
    pix = shiny_renderer.rig.project(hit)
    diff = np.where(dull < 0.2, shiny - dull, 0.0).astype(np.float64)
    cols = np.arange(int(pix[:, 0].min()) + 5, int(pix[:, 0].max()) - 5)
    expected = np.interp(cols, pix[:, 0], pix[:, 1])
    rows = np.rint(expected).astype(int)[None, :] + np.arange(-12, 13)[:, None]
    vals = diff[rows, cols[None, :]]
    assert len(cols) > 50 and np.all(vals.sum(axis=0) > 1.0), "the second line is missing in some columns"
    centre = (vals * rows).sum(axis=0) / vals.sum(axis=0)
    assert np.max(np.abs(centre - expected)) < 0.5, f"second line {np.max(np.abs(centre - expected)):.2f} px off the mirror's"


def test_stripe_width_follows_the_sheet_thickness():
    """On the flat belt the stripe's sigma is the sheet's (through the 40 deg incidence) combined with the lens blur."""
    scene = scene_with(camera_tilt_deg=(0.0, 0.0, 0.0), dist_coeffs=(0, 0, 0, 0, 0), sheet_sigma_mm=0.3, psf_px=0.8)
    img = Renderer(scene).stripe(0.0).astype(np.float64)
    col = img[:, 300:450].mean(axis=1)
    rows = np.arange(len(col))
    mean = (col * rows).sum() / col.sum()
    sigma = math.sqrt((col * (rows - mean) ** 2).sum() / col.sum())
    px = scene.mm_per_px  # at the belt
    sheet_px = scene.sheet_sigma_mm / math.cos(math.radians(scene.sheet_deg)) / px
    # the sub-sheets sample the sheet's Gaussian to about +-2 sigma: their spread is a little under one sigma
    from stripeline.sim.envelope.render import SUB_SHEETS
    w = np.exp(-0.5 * SUB_SHEETS ** 2)
    spread = math.sqrt((w * SUB_SHEETS ** 2).sum() / w.sum())
    assert 0.8 < spread < 1.0
    expected = math.sqrt((spread * sheet_px) ** 2 + scene.psf_px ** 2)
    assert sigma == pytest.approx(expected, rel=0.08)


# ---- encoder, camera, noise ------------------------------------------------------------------

def test_encoder_and_camera_model():
    scene = random_scene(5)
    scan = render_scan(scene)
    t = np.array([r[0] for r in scan.records]) * 1e-6
    counts = np.array([r[1] for r in scan.records])
    assert MM_PER_COUNT == pytest.approx(math.pi * 30.0 / 500.0)
    assert np.all(np.diff(t) > 0) and np.all(np.diff(counts) >= 0)
    assert np.median(np.diff(t)) == pytest.approx(1.0 / scene.fps, rel=0.01)
    # each frame logs the count at its exposure: floor(true travel / mm per count)
    np.testing.assert_array_equal(counts, np.floor(scan.travel_mm / scene.mm_per_count).astype(int))
    np.testing.assert_allclose(scan.travel_mm, belt_travel(scene, t), atol=1e-4)  # t_us is rounded to 1 us
    speed = np.gradient(belt_travel(scene, np.linspace(0, 20, 4001)), 20 / 4000)
    assert speed.min() >= scene.speed_mm_s * (1 - scene.wobble) - 1e-6
    assert speed.max() <= scene.speed_mm_s * (1 + scene.wobble) + 1e-6
    frame = np.stack(scan.frames[:3]).astype(float)
    assert frame.dtype == float and scan.frames[0].dtype == np.uint8 and scan.frames[0].shape == (480, 752)
    # read noise: the difference of two frames' dark rows has sigma sqrt(2) * noise
    dark = (frame[1] - frame[2])[400:470]
    assert np.std(dark) == pytest.approx(math.sqrt(2) * scene.noise_dn, rel=0.25, abs=0.4)


def test_calibration_is_a_valid_calibration_file_of_the_rig():
    from stripeline.edge.calibration import Calibration  # the file format's validation only

    scene = random_scene(8)
    renderer = Renderer(scene)
    data = json.loads(json.dumps(renderer.rig.calibration(scene)))
    calib = Calibration.from_dict(data, source="envelope")
    assert calib.distortion_model == "brown"
    # the belt plane is z = 0 of the world, the camera sits camera_height_mm above it
    assert -data["belt_plane"]["d"] == pytest.approx(scene.camera_height_mm)
    assert np.linalg.norm(data["motion_per_count"]) == pytest.approx(MM_PER_COUNT)
    # the laser plane holds the sheet's foot (the world x axis) and the generator
    rot, centre = renderer.rig.rotation, renderer.rig.centre
    n, d = np.array(data["laser_plane"]["normal"]), data["laser_plane"]["d"]
    for world in ([-40.0, 0.0, 0.0], [55.0, 0.0, 0.0], list(renderer.rig.source)):
        cam = rot @ (np.array(world) - centre)
        assert cam @ n == pytest.approx(d, abs=1e-9)


def test_same_seed_same_scan_and_json_scene():
    a, b = random_scene(12), random_scene(12)
    assert a.to_dict() == b.to_dict()
    json.dumps(a.to_dict())
    for scene in (a, b):  # a short stretch of the scan is enough
        scene.end_mm = scene.start_mm + 12.0
    sa, sb = render_scan(a), render_scan(b)
    assert len(sa.frames) > 5
    assert sa.records == sb.records
    assert all(np.array_equal(x, y) for x, y in zip(sa.frames[::10], sb.frames[::10]))
    assert random_scene(13).to_dict() != a.to_dict()


# ---- truth -----------------------------------------------------------------------------------

KIND_EXAMPLES = [
    EnvelopePart("cylinder", x_mm=3.0, y_mm=-2.0, radius_mm=17.0, height_mm=20.0, tilt_deg=28.0, azimuth_deg=123.0),
    EnvelopePart("box", x_mm=-4.0, y_mm=5.0, width_mm=31.0, length_mm=22.0, angle_deg=37.0, height_mm=25.0, tilt_deg=19.0, azimuth_deg=301.0),
    EnvelopePart("wedge", x_mm=0.0, y_mm=0.0, width_mm=20.0, length_mm=44.0, angle_deg=10.0, height_mm=14.0, tilt_deg=14.0, azimuth_deg=100.0),
    EnvelopePart("dome", x_mm=1.0, y_mm=2.0, radius_mm=20.0, height_mm=6.0, cap_mm=11.0),
    EnvelopePart("cap", x_mm=-1.0, y_mm=1.0, radius_mm=22.0, height_mm=16.0),
]


@pytest.mark.parametrize("part", KIND_EXAMPLES, ids=[p.kind for p in KIND_EXAMPLES])
def test_true_measurements_match_fine_numeric_integration(part):
    _, classes = class_borders()
    truth = part.truth(classes)
    step = 0.02
    x0, x1, y0, y1 = part.bounds()
    xs = np.arange(x0 - 1, x1 + 1, step) + step / 2
    ys = np.arange(y0 - 1, y1 + 1, step) + step / 2
    xx, yy = np.meshgrid(xs, ys)
    z = part.top(xx, yy)
    foot = z > RIM_MM
    area = foot.sum() * step * step
    assert area == pytest.approx(truth["footprint_mm2"], rel=2e-3)
    assert (z[foot].sum() * step * step) == pytest.approx(truth["volume_mm3"], rel=2e-3)
    assert z.max() == pytest.approx(truth["max_height_mm"], abs=0.05)
    assert (z.max() - z[foot].min()) == pytest.approx(truth["top_range_mm"], abs=0.05)
    cx, cy = (xx[foot].mean(), yy[foot].mean())
    assert np.hypot(cx - truth["centroid_mm"][0], cy - truth["centroid_mm"][1]) < 0.02
    assert truth["class"] == ("flat" if truth["top_range_mm"] < 3 else "low-slope" if truth["top_range_mm"] < 15 else "steep-slope")


def test_random_scenes_cover_the_envelope():
    """Over 100 scenes: every kind, tops 0-35 deg in all directions, parts near both borders, the camera and belt ranges."""
    scenes = [random_scene(s, short=False) for s in range(100)]
    parts = [p for s in scenes for p in s.parts]
    _, classes = class_borders()
    truths = [p.truth(classes) for p in parts]
    assert {p.kind for p in parts} == {"cylinder", "box", "wedge", "dome", "cap"}
    tilts = [p.tilt_deg for p in parts if p.planar]
    assert max(tilts) > 30 and min(tilts) == 0 and max(tilts) <= 35
    az = np.array([p.azimuth_deg % 360 for p in parts if p.planar and p.tilt_deg > 5])
    assert len(np.unique((az // 90).astype(int))) == 4
    for border in (3.0, 15.0):
        assert sum(abs(t["top_range_mm"] - border) < 1.0 for t in truths) >= 5
    assert all(5.0 <= t["max_height_mm"] <= 60.0 for t in truths)
    assert all(t["top_range_mm"] >= 0 and t["footprint_mm2"] > 100 for t in truths)
    assert {t["class"] for t in truths} == {"flat", "low-slope", "steep-slope"}
    assert any(p.specular > 0 for p in parts) and any(p.albedo > 0.3 for p in parts) and any(p.albedo < 0.2 for p in parts)
    speeds = [s.speed_mm_s for s in scenes]
    fps = [s.fps for s in scenes]
    assert min(speeds) < 15 and max(speeds) > 55 and min(fps) < 45 and max(fps) > 115
    assert max(s.noise_dn for s in scenes) > 2.7 and min(s.noise_dn for s in scenes) < 0.8
    assert max(s.ambient_dn for s in scenes) > 25 and max(s.wobble for s in scenes) > 0.27
    assert {len(s.parts) for s in scenes} == {1, 2}
    for s in scenes:  # every part's highest corners are in view when the sheet crosses them
        rig = Renderer(s).rig
        for p in s.parts:
            x0, x1, y0, y1 = p.bounds()
            z = p.truth(classes)["max_height_mm"]
            theta = math.radians(s.sheet_deg)
            corners = np.array([[x, -z * math.tan(theta), z] for x in (x0, x1)] + [[x, 0.0, 0.0] for x in (x0, x1)])
            pix = rig.project(corners)
            assert np.all((pix[:, 0] > 2) & (pix[:, 0] < 749) & (pix[:, 1] > 2) & (pix[:, 1] < 477)), (s.seed, p.kind, pix)
    for s in scenes:  # parts never overlap
        if len(s.parts) == 2:
            a, b = s.parts
            xx, yy = np.meshgrid(np.linspace(-80, 80, 400), np.linspace(0, 200, 500))
            assert not np.any(a.inside(xx, yy) & b.inside(xx, yy)), s.seed


def test_specular_tilted_top_mirrors_the_sheet_where_its_normal_says():
    """A shiny top facing away from the light (35 deg) mirrors the sheet down behind it: the second line lies where
    the primary line's points, mirrored in the top's analytic normal, meet the belt."""
    part = dict(kind="cylinder", x_mm=0.0, y_mm=30.0, radius_mm=12.0, height_mm=10.0, tilt_deg=35.0, azimuth_deg=270.0,
                albedo=0.1)
    travel = 30.0 + 10.0 * math.tan(math.radians(40.0))  # the sheet crosses the top's centre
    dull_renderer = Renderer(scene_with(EnvelopePart(**part)))
    dull = dull_renderer.stripe(travel)
    shiny = Renderer(scene_with(EnvelopePart(**part, specular=0.5))).stripe(travel)
    calibration = dull_renderer.rig.calibration(dull_renderer.scene)
    rig = dull_renderer.rig
    cols, rows = column_peaks(dull)
    world = triangulate(calibration, cols, rows) @ rig.rotation + rig.centre
    on_top = world[:, 2] > 3.0
    assert on_top.sum() > 50
    a = math.radians(35.0)
    normal = np.array([0.0, math.sin(a), math.cos(a)])  # rises towards -y: faces +y, away from the source
    incoming = world[on_top] - rig.source
    incoming /= np.linalg.norm(incoming, axis=1, keepdims=True)
    mirrored = incoming - 2 * (incoming @ normal)[:, None] * normal
    assert np.all(mirrored[:, 2] < 0)
    land = world[on_top] + (-world[on_top, 2] / mirrored[:, 2])[:, None] * mirrored
    pix = rig.project(land)
    inside = (pix[:, 0] > 5) & (pix[:, 0] < 745) & (pix[:, 1] > 15) & (pix[:, 1] < 465)
    assert inside.sum() > 30, "the mirrored line should land in view"
    diff = np.where(dull < 0.2, shiny - dull, 0.0).astype(np.float64)
    u = np.rint(pix[inside, 0]).astype(int)
    expected = pix[inside, 1]
    win = np.rint(expected).astype(int)[None, :] + np.arange(-12, 13)[:, None]
    vals = diff[win, u[None, :]]
    lit = vals.sum(axis=0) > 1.0
    assert lit.mean() > 0.9, "the second line is missing where the mirror sends it"
    centre = (vals[:, lit] * win[:, lit]).sum(axis=0) / vals[:, lit].sum(axis=0)
    assert np.median(np.abs(centre - expected[lit])) < 0.5


def test_cells_above_truth_counts_only_cells_above_the_band():
    """The map check: the true surface itself passes; a cell lifted 1.5 mm on a flat top fails; a cell given the top's
    height one column past a wall is inside the step band and passes."""
    from stripeline.sim.envelope.compare import PipelineResult, cells_above_truth, step_band
    from stripeline.sim.envelope.render import EnvelopeScan

    box = EnvelopePart("box", x_mm=0.0, y_mm=30.0, width_mm=30.0, length_mm=20.0, height_mm=12.0, albedo=0.1)
    scene = scene_with(box)
    scan = EnvelopeScan(scene, [], [], np.arange(0.0, 40.0, 0.4), {}, {}, Renderer(scene).rig)
    pitch = 0.21
    xs = -30.0 + pitch * np.arange(300)
    ys = 5.0 + pitch * np.arange(240)
    z = scene.height(xs[None, :], ys[:, None]).astype(np.float32)
    result = PipelineResult([], z, xs, ys, pitch)
    assert cells_above_truth(scan, result)["above"] == 0
    bx, by = step_band(scan, pitch)
    assert bx == pytest.approx(pitch + MM_PER_COUNT) and by > bx
    lifted = z.copy()
    r, c = np.argmin(np.abs(ys - 30.0)), np.argmin(np.abs(xs - 0.0))
    lifted[r, c] += 1.5
    c_out = np.argmin(np.abs(xs - (15.0 + pitch)))  # one column outside the wall at x = 15
    lifted[r, c_out] = 12.0
    r_far = np.argmin(np.abs(ys - (40.0 + by + 0.5)))  # beyond the band past the far wall (y = 40)
    lifted[r_far, c] = 12.0
    cells = cells_above_truth(scan, PipelineResult([], lifted, xs, ys, pitch))
    assert cells["above"] == 2, cells
    assert sorted(round(e[1], 1) for e in cells["examples"]) == sorted([round(ys[r], 1), round(ys[r_far], 1)])

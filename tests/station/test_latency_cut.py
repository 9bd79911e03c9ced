"""The part end's work made cheaper (issue 16) computes what it computed before: the light-sheet air check
and the encoder span, each against the previous implementation kept here verbatim, on a rendered scan's
samples (the sim's renderer, an independent model of the camera); and the cut of a window still measures
each part against the renderer's truth. Orders of events, not times, are test_station_latency.py's."""

import itertools
import math

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.daemon.pipeline import LaserPipeline
from stripeline.edge.laser import scan as scan_module
from stripeline.edge.parts.inspect import encoder_span
from stripeline.edge.parts.segment import segment
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, scan_frames

CPM = 500 / (math.pi * 30.0)
START = 10_000
PARTS = [PartSpec("cylinder", x_mm=-4.0, y_mm=40.0, radius_mm=17.0, height_mm=20.0),
         PartSpec("cylinder", x_mm=5.0, y_mm=105.0, radius_mm=18.0, height_mm=22.0, slope_deg=25.0, slope_dir_deg=40.0)]


def previous_not_under_light(group, y, z, *, sheet_s, above, beyond, spread=None):
    """scan._not_under_light before issue 16 (commit 91c932a), unchanged but for its docstring."""
    n = len(z)
    if n < 2:
        return np.ones(n, dtype=bool)
    sign = 1.0 if sheet_s < 0 else -1.0
    a = abs(sheet_s)
    group = np.asarray(group, dtype=np.float64)
    u = sign * np.asarray(y, dtype=np.float64)
    foot = u + a * np.asarray(z, dtype=np.float64)
    span = float(np.nanmax(np.abs(foot)) + np.nanmax(np.abs(u)) + 10.0) * 4.0
    order = np.lexsort((foot, group))
    key = group[order] * span + foot[order]
    reach = np.maximum.accumulate(group[order] * span + u[order]) - group[order] * span
    limit = foot - a * above
    spread = np.zeros(n) if spread is None else np.asarray(spread, dtype=np.float64)
    air = np.ones(n, dtype=bool)
    for fraction, side in itertools.product((0.0, 0.5, 1.0), (-1.0, 0.0, 1.0)):
        g = group + np.rint(fraction * spread) + side
        last = np.searchsorted(key, g * span + limit, side="left") - 1
        first = np.searchsorted(key, g * span - 0.5 * span, side="left")
        has = last >= first
        here = np.zeros(n, dtype=bool)
        here[has] = reach[last[has]] > u[has] + beyond
        air &= here
    return ~air


def previous_encoder_span(region, heightmap, encoders, rows_y, rows_z, threshold_mm):
    """inspect.encoder_span before issue 16, unchanged but for its docstring."""
    ys = heightmap.ys[region.rows]
    y_lo, y_hi = ys[0], ys[-1]
    c0, c1 = region.cols.start, region.cols.stop
    hits = []
    for encoder, y_row, z_row in zip(encoders, rows_y, rows_z):
        y, z = y_row[c0:c1], z_row[c0:c1]
        with np.errstate(invalid="ignore"):
            on = (z > threshold_mm) & (y >= y_lo) & (y <= y_hi)
        if on.any():
            hits.append(encoder)
    return [int(min(hits)), int(max(hits))] if hits else [0, 0]


@pytest.fixture(scope="module")
def scanned():
    calib = paper_calibration(image_size=(376, 240), mm_per_px=0.42, mm_per_count=1.0 / CPM)
    pipeline = LaserPipeline(Calibration.from_dict(calib))
    for _, encoder, frame, _ in scan_frames(calib, PARTS, BeltMotion(speed_mm_s=45.0, wobble=0.0), fps=40.0, start_count=START):
        pipeline.add_frame(frame, encoder)
    return pipeline


def test_the_light_sheet_air_check_is_the_previous_one(scanned):
    b = scanned.builder
    Y, Z = np.vstack(b._rows_y), np.vstack(b._rows_z).astype(np.float64)
    col = np.broadcast_to(np.arange(Y.shape[1]), Y.shape)
    ok = np.isfinite(Y) & np.isfinite(Z)
    g, y, z = col[ok].astype(np.float64), Y[ok], Z[ok]
    assert (z > 5).sum() > 1000                                 # parts in it, not only belt
    rng = np.random.default_rng(4)
    for spread in (None, np.clip(rng.normal(0, 20, len(z)), -60, 60), np.full(len(z), -60.0)):
        for sheet_s in (b.sheet_s, -b.sheet_s):
            kw = dict(sheet_s=sheet_s, above=3 * b.noise_z, beyond=b.pitch, spread=spread)
            now = scan_module._not_under_light(g, y, z, **kw)
            assert np.array_equal(now, previous_not_under_light(g, y, z, **kw))
    assert not now.all()                                        # it did call some samples air


def test_the_encoder_span_is_the_previous_one_and_the_cut_measures_the_parts(scanned):
    b = scanned.builder
    hm = b.heightmap()
    regions = segment(hm, scanned.recipe.segmentation)
    assert len(regions) == len(PARTS)
    for region in regions:
        for threshold in (0.5, 1.5, 30.0):
            assert encoder_span(region, hm, *b.profile_spans(), threshold) == \
                previous_encoder_span(region, hm, *b.profile_spans(), threshold)
    assert encoder_span(regions[0], hm, [], [], [], 0.5) == [0, 0]
    for part in PARTS:
        _, _, y0, y1 = part.bounds()
        cuts = scanned.cut(START + int(y0 * CPM) - 40, START + int(y1 * CPM) + 40)
        assert len(cuts) == 1
        record = cuts[0][0]
        truth = part.truth()
        assert abs(record["max_height_mm"] - truth["max_height_mm"]) < 0.6           # the renderer's truth
        assert abs(record["footprint_mm2"] / truth["footprint_mm2"] - 1) < 0.08


@pytest.fixture(scope="module")
def varied():
    """Cylinders with tilted tops, a box and a dome (the paper's set), and two parts side by side."""
    from stripeline.sim.laser_scene import paper_parts

    calib = paper_calibration(image_size=(376, 240), mm_per_px=0.42, mm_per_count=1.0 / CPM)
    parts = paper_parts() + [PartSpec("cylinder", x_mm=-30.0, y_mm=330.0, radius_mm=12.0, height_mm=30.0),
                             PartSpec("cylinder", x_mm=28.0, y_mm=332.0, radius_mm=10.0, height_mm=8.0)]
    pipeline = LaserPipeline(Calibration.from_dict(calib))
    for _, encoder, frame, _ in scan_frames(calib, parts, BeltMotion(speed_mm_s=45.0, wobble=0.2), fps=40.0,
                                            start_count=START, seed=7):
        pipeline.add_frame(frame, encoder)
    return pipeline, parts


def test_a_map_of_the_parts_columns_is_the_whole_maps_there(varied):
    pipeline, parts = varied
    b = pipeline.builder
    whole = b.heightmap()
    y0, y1 = whole.ys[0], whole.ys[-1]
    full = b.heightmap(y0, y1)
    cols = b.part_columns(y0, y1, above_mm=1.0, margin_mm=8.0)
    assert cols is not None and cols[1] - cols[0] < 0.95 * full.z.shape[1]
    crop = b.heightmap(y0, y1, columns=cols)
    assert crop.z.shape == full.z.shape and (crop.x0, crop.y0, crop.pitch) == (full.x0, full.y0, full.pitch)
    k0, k1 = cols
    assert np.array_equal(crop.z[:, k0:k1], full.z[:, k0:k1], equal_nan=True)
    assert np.isnan(crop.z[:, :k0]).all() and np.isnan(crop.z[:, k1:]).all()
    assert b.part_columns(y0, y1, above_mm=500.0, margin_mm=8.0) is None      # nothing that tall
    assert np.isnan(b.heightmap(y0, y1, columns=(5, 5)).z).all()


def test_the_cut_of_the_parts_columns_measures_what_the_whole_width_did(varied, monkeypatch):
    pipeline, parts = varied
    b = pipeline.builder
    lo = min(p.bounds()[2] for p in parts)
    hi = max(p.bounds()[3] for p in parts)
    step = 25.0                                   # windows of the scan, each with its padding
    windows = [(START + int((y - 3) * CPM), START + int((y + step + 3) * CPM)) for y in np.arange(lo - 5, hi + 5, step)]
    cropped = [pipeline.cut(*w) for w in windows]
    with monkeypatch.context() as m:
        m.setattr(type(b), "part_columns", lambda self, *a, **k: None)
        whole = [pipeline.cut(*w) for w in windows]
    assert sum(len(c) for c in whole) >= len(parts) - 2        # the windows did hold parts
    for got, want in zip(cropped, whole):
        assert len(got) == len(want)
        for (rec_c, patch_c, meta_c), (rec_w, patch_w, meta_w) in zip(got, want):
            assert rec_c == rec_w and meta_c == meta_w
            assert np.array_equal(patch_c, patch_w, equal_nan=True)


def test_segmenting_the_seen_columns_finds_the_whole_maps_regions(varied):
    from stripeline.edge.parts.inspect import segment_seen

    pipeline, _ = varied
    b = pipeline.builder
    whole = b.heightmap()
    y0, y1 = whole.ys[0], whole.ys[-1]
    crop = b.heightmap(y0, y1, columns=b.part_columns(y0, y1, above_mm=1.0, margin_mm=8.0))
    params = pipeline.recipe.segmentation
    want, got = segment(crop, params), segment_seen(crop, params)
    assert len(want) >= 5 and len(got) == len(want)
    for a, r in zip(got, want):
        assert (a.rows, a.cols) == (r.rows, r.cols) and np.array_equal(a.mask, r.mask)
    assert segment_seen(type(crop)(np.full((4, 4), np.nan, np.float32), 0.0, 0.0, (1.0, 1.0)), params) == []


def test_each_result_is_out_before_its_part_reaches_the_diverter(scanned):
    """Orders of events in encoder counts, as the processing thread runs them: frames in one by one, a window
    ready at a frame, cut there (before the next frame is taken in); the failing part's reject count, its
    centre's count plus the diverter's distance, must still lie ahead of the belt, at examples/station.toml's
    diverter and at the demo's (the nearest one)."""
    import tomllib
    from pathlib import Path

    from stripeline.edge.daemon.windows import PartWindows
    from stripeline.sim.demo import DemoGeometry

    root = Path(__file__).resolve().parents[2]
    g = DemoGeometry()
    offsets = {"examples/station.toml": tomllib.loads((root / "examples" / "station.toml").read_text())["mcu"]["reject_offset"],
               "demo": int(round((g.diverter_mm - g.laser_mm) * CPM))}
    calib = paper_calibration(image_size=(376, 240), mm_per_px=0.42, mm_per_count=1.0 / CPM)
    pipeline = LaserPipeline(Calibration.from_dict(calib))
    windows = PartWindows(pipeline, virtual=True, gate_to_laser=600, padding=pipeline.min_padding_counts)
    results = []
    for _, encoder, frame, _ in scan_frames(calib, PARTS, BeltMotion(speed_mm_s=45.0, wobble=0.0), fps=40.0, start_count=START):
        for window in windows.advance(encoder, pipeline.add_frame(frame, encoder)):
            results += [(encoder, record) for record, _, _ in pipeline.cut(window.start, window.end)]
    assert len(results) == len(PARTS)
    for (belt, record), part in zip(results, PARTS):
        tail = START + part.bounds()[3] * CPM
        assert tail <= belt                                   # decided once the tail has passed, not before
        for name, offset in offsets.items():
            assert belt < record["centre_count"] + offset, (name, belt, record["centre_count"], offset)


def test_the_profile_join_rule_is_the_previous_one(scanned):
    """ScanBuilder._joins_x (per frame, the capacity's largest share) against its previous form, np.cross and
    np.linalg.norm, on a profile's neighbour pairs and random chords (steps, flats, degenerate)."""
    b = scanned.builder

    def previous(x_a, y_a, z_a, x_b, y_b, z_b):
        dx, dy, dz = x_b - x_a, y_b - y_a, z_b - z_a
        dz_eff = np.sign(dz) * np.maximum(np.abs(dz) - b.noise_z, 0.0)
        dy_eff = dy * np.divide(dz_eff, dz, out=np.zeros_like(dz), where=dz != 0)
        t = np.stack([dx, dy_eff, dz_eff], axis=-1)
        norm_t = np.linalg.norm(t, axis=-1)
        ray = np.array([0.0, b.sheet_s, 1.0]) / np.hypot(b.sheet_s, 1.0)
        view = np.stack(b._camera_view(0.5 * (x_a + x_b), 0.5 * (y_a + y_b), 0.5 * (z_a + z_b)), axis=-1)
        view /= np.linalg.norm(view, axis=-1, keepdims=True)
        sin_min = np.sin(np.radians(b.params.min_incidence_deg))
        with np.errstate(invalid="ignore", divide="ignore"):
            to_light = np.linalg.norm(np.cross(t, ray), axis=-1) / norm_t
            # (h10map) and every ray of the fan from the unleaning one to the most leaning (scan._to_fan),
            # sampled densely: the rule's exact arc minimum must agree away from the threshold
            lean = -(0.5 * (x_a + x_b) - b._camera0[0]) / np.maximum(
                scan_module.SOURCE_HEIGHT_SHARE * b._camera0[2] - 0.5 * (z_a + z_b), 1.0)
            for f in np.linspace(0.0, 1.0, 401):
                r = np.stack([f * lean, np.full_like(lean, b.sheet_s), np.ones_like(lean)], axis=-1)
                r /= np.linalg.norm(r, axis=-1, keepdims=True)
                to_light = np.minimum(to_light, np.linalg.norm(np.cross(t, r), axis=-1) / norm_t)
            to_camera = np.linalg.norm(np.cross(t, view), axis=-1) / norm_t
        near = (np.abs(to_light - sin_min) < 1e-4) | (np.abs(to_camera - sin_min) < 1e-4)
        return ((to_light >= sin_min) & (to_camera >= sin_min)) | (norm_t <= 1e-9), near

    rng = np.random.default_rng(8)
    n = 20_000
    x_a = rng.uniform(-60, 60, n)
    y_a = rng.uniform(0, 300, n)
    z_a = rng.choice([0.0, 5.0, 20.0], n) + rng.normal(0, 0.05, n)
    x_b = x_a + rng.choice([0.0, 0.4, 1.2], n)
    y_b = y_a + rng.normal(0, 0.5, n)
    z_b = z_a + rng.choice([0.0, 0.02, 3.0, -15.0], n)
    args = (x_a, y_a, z_a, x_b, y_b, z_b)
    now = b._joins_x(*args)
    ref, near = previous(*args)
    assert np.array_equal(now[~near], ref[~near]) and near.mean() < 0.01 and 0 < now.mean() < 1
    row = scanned.builder
    p = np.isfinite(row._rows_z[len(row._rows_z) // 2])
    xs = row.grid_x[p]
    ys, zs = row._rows_y[len(row._rows_z) // 2][p], row._rows_z[len(row._rows_z) // 2][p].astype(np.float64)
    pair = (xs[:-1], ys[:-1], zs[:-1], xs[1:], ys[1:], zs[1:])
    ref, near = previous(*pair)
    assert np.array_equal(b._joins_x(*pair)[~near], ref[~near])

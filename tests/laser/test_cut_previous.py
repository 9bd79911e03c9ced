"""The cut's height map made cheaper (issue 16, round 5) computes what it computed before: the sort by column,
the two air checks along a column and the count of frames between two samples, each against the implementation
before the change (commit 4e29838) kept here verbatim, on a rendered scan's samples (the sim's renderer, an
independent model of the camera) and on random samples with ties; measure reads a builder's 2-D rows as it read
the old per-profile list."""

import math

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.daemon.pipeline import LaserPipeline
from stripeline.edge.laser import scan as scan_module
from stripeline.edge.parts import measure as measure_module
from stripeline.edge.parts.recipe import Recipe
from stripeline.edge.parts.rim import wall_points
from stripeline.edge.parts.segment import segment
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, scan_frames

CPM = 500 / (math.pi * 30.0)
PARTS = [PartSpec("box", x_mm=3.0, y_mm=30.0, length_mm=24.0, width_mm=18.0, height_mm=12.0, angle_deg=20.0),
         PartSpec("dome", x_mm=-4.0, y_mm=75.0, radius_mm=14.0, height_mm=10.0),
         PartSpec("cylinder", x_mm=5.0, y_mm=120.0, radius_mm=15.0, height_mm=20.0, slope_deg=25.0, slope_dir_deg=40.0)]


def previous_under_envelope(group, key, z, joins, reach: float, max_shift: int = 12):
    """scan._under_envelope at 4e29838, unchanged but for its docstring."""
    n = len(z)
    lower = np.zeros(n, dtype=bool)
    for shift in range(1, max_shift + 1):
        if shift >= n:
            break
        same = (group[shift:] == group[:-shift]) & (key[shift:] - key[:-shift] <= reach)
        if not same.any():
            break
        idx = np.flatnonzero(same)
        step = ~joins(idx, idx + shift)
        hi_right = z[idx + shift] > z[idx]
        lower[idx[step & hi_right]] = True
        lower[idx[step & ~hi_right] + shift] = True
    return ~lower


def previous_not_seen_through(group, key, z, sight, reach: float, above: float, max_shift: int = 8):
    """scan._not_seen_through at 4e29838, unchanged but for its docstring."""
    n = len(z)
    order = np.lexsort((sight, group))
    gs, ss, zs, ks = group[order], sight[order], z[order], key[order]
    through = np.zeros(n, dtype=bool)
    for shift in range(1, max_shift + 1):
        if shift >= n:
            break
        same = (gs[shift:] == gs[:-shift]) & (ss[shift:] - ss[:-shift] <= reach)
        if not same.any():
            break
        same &= np.abs(ks[shift:] - ks[:-shift]) >= 0.5 * reach
        dz = zs[shift:] - zs[:-shift]
        through[:-shift] |= same & (dz < -above)
        through[shift:] |= same & (dz > above)
    keep = np.ones(n, dtype=bool)
    keep[order[through]] = False
    return keep


def previous_between(g, frame, g_right, f_lo, f_hi):
    """ScanBuilder.heightmap's count at 4e29838: frames of the column g_right seen strictly between f_lo and f_hi,
    from every (column, frame) in g, frame."""
    span = float(frame.max() + 2)
    seen_frames = np.unique(g * span + frame)
    return (np.searchsorted(seen_frames, g_right * span + f_hi)
            - np.searchsorted(seen_frames, g_right * span + f_lo, side="right"))


@pytest.fixture(scope="module")
def samples():
    """A rendered scan's samples as the height map takes them: column by column, each frame by frame."""
    calib = paper_calibration(image_size=(376, 240), mm_per_px=0.42, mm_per_count=1.0 / CPM)
    pipeline = LaserPipeline(Calibration.from_dict(calib))
    for _, encoder, frame, _ in scan_frames(calib, PARTS, BeltMotion(speed_mm_s=45.0, wobble=0.0), fps=40.0,
                                            start_count=10_000):
        pipeline.add_frame(frame, encoder)
    b = pipeline.builder
    _, Y, Z = b.profile_spans()
    valid = (np.isfinite(Y) & np.isfinite(Z)).T
    g = np.repeat(np.arange(Y.shape[1], dtype=np.float64), valid.sum(axis=1))
    frame = np.broadcast_to(np.arange(Y.shape[0], dtype=np.float64)[:, None], Y.shape).T[valid]
    key, z = Y.T[valid], Z.T[valid].astype(np.float64)
    assert (z > 5).sum() > 1000                                   # parts in it, not only belt
    return b, g, key, z, frame


def test_the_sort_by_column_is_lexsort(samples):
    b, g, key, z, frame = samples
    rng = np.random.default_rng(5)
    sight = key - b._view_slope(b.grid_x[g.astype(np.intp)]) * z
    row_major = np.lexsort((g, frame))                            # the same samples frame by frame
    cases = [(key, g), (sight, g), (key[row_major], g[row_major]),
             # ties in value within a column and across, columns out of order, a value range that rounds
             (np.round(rng.normal(0, 3, 5000), 1), rng.integers(0, 40, 5000).astype(np.float64)),
             (1e9 + rng.integers(0, 3, 3000) * 1e-7, rng.integers(0, 3, 3000).astype(np.float64)),
             (rng.normal(0, 1, 2000), rng.normal(0, 100, 2000)),  # groups that are not integers
             (np.array([1.0, np.nan, 0.0, 2.0]), np.array([0.0, 0.0, 0.0, 1.0])),  # non-finite: lexsort's own
             (np.array([1.0, -np.inf, 0.0]), np.zeros(3)), (np.zeros(1), np.zeros(1)), (np.zeros(0), np.zeros(0))]
    for values, group in cases:
        assert np.array_equal(scan_module._by_column(values, group), np.lexsort((values, group)))


def test_the_air_checks_along_a_column_are_the_previous_ones(samples):
    b, g, key, z, frame = samples
    sight = key - b._view_slope(b.grid_x[g.astype(np.intp)]) * z
    for reach, above in ((b.pitch, 3 * b.noise_z), (4 * b.pitch, 0.0), (0.2 * b.pitch, 0.5)):
        now = scan_module._not_seen_through(g, key, z, sight, reach, above)
        assert np.array_equal(now, previous_not_seen_through(g, key, z, sight, reach, above))
    assert not now.all()                                          # it did call some samples air
    order = np.lexsort((frame, key, g))
    gs, ks, zs = g[order], key[order], z[order]
    xg = b.grid_x[gs.astype(np.intp)]

    def joins(i, j):
        return b._joins_y(xg[i], ks[i], zs[i], ks[j], zs[j])

    for reach in (0.5 * b.pitch, 3.0 * b.pitch):
        now = scan_module._under_envelope(gs, ks, zs, joins, reach)
        assert np.array_equal(now, previous_under_envelope(gs, ks, zs, joins, reach))
    assert not now.all()


def test_the_frames_between_two_samples_are_counted_as_before(samples):
    b, g, key, z, frame = samples
    rng = np.random.default_rng(8)
    n_rows, n_cols = int(frame.max()) + 1, int(g.max()) + 1
    sampled = np.zeros((n_rows, n_cols), dtype=bool)
    sampled[frame.astype(np.intp), g.astype(np.intp)] = True
    # pairs as the map has them (neighbours in a column, and across two columns) and random ones, f_lo = f_hi too
    order = np.lexsort((frame, key, g))
    fa, fb, gr = frame[order][:-1], frame[order][1:], g[order][1:]
    ra, rb = rng.integers(0, n_rows, 4000).astype(np.float64), rng.integers(0, n_rows, 4000).astype(np.float64)
    for f_a, f_b, g_right in ((fa, fb, gr), (ra, rb, rng.integers(0, n_cols, 4000).astype(np.float64)),
                              (ra, ra, g[:4000])):
        f_lo, f_hi = np.minimum(f_a, f_b), np.maximum(f_a, f_b)
        now = scan_module._marked_between(sampled, f_lo.astype(np.intp), f_hi.astype(np.intp), g_right.astype(np.intp))
        assert np.array_equal(now, previous_between(g, frame, g_right, f_lo, f_hi))
    assert (now < 0).any()                                        # a frame's own mark counted off (f_lo = f_hi)


def test_measure_reads_2d_rows_as_the_old_list(samples, monkeypatch):
    """measure (its rim's wall_points, a dome's flank) on ScanBuilder.profile_spans()'s 2-D rows and on the
    per-profile list of rows profile_spans gave before: the same measurements."""
    b = samples[0]
    encoders, Y, Z = b.profile_spans()
    hm = b.heightmap()
    regions = segment(hm, Recipe.default().segmentation)
    assert len(regions) == len(PARTS)
    walls = []

    def spy(*args, **kwargs):
        walls.append(wall_points(*args, **kwargs))
        return walls[-1]

    monkeypatch.setattr(measure_module, "wall_points", spy)
    models = []
    for region in regions:
        now = measure_module.measure(hm, region, profiles=(encoders, Y, Z), sheet_s=b.sheet_s)
        old = measure_module.measure(hm, region, profiles=(list(encoders), list(Y), list(Z)), sheet_s=b.sheet_s)
        assert now == old
        models.append(now["top_model"])
    assert "robust" in models and "plane" in models              # a dome's flank and a planar top's rim asked
    assert any(len(x) for x, _ in walls)                          # and a lit wall was found under a rim

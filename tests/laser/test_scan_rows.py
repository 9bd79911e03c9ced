"""ScanBuilder's profiles in row buffers (issue 16: a cut's profiles are a slice, not a stack): what drop_before
frees is what the per-row rule freed, a view handed out never changes while frames come and go, memory follows
what is kept, and a daemon's cuts with profiles forgotten between them are the cuts of a builder that kept all.
Frames come from the sim's renderer (an independent model of the camera)."""

import math

import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.daemon.pipeline import LaserPipeline
from stripeline.edge.laser.scan import _Rows
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, scan_frames

CPM = 500 / (math.pi * 30.0)
START = 10_000
PARTS = [PartSpec("box", x_mm=3.0, y_mm=30.0, length_mm=24.0, width_mm=18.0, height_mm=12.0),
         PartSpec("cylinder", x_mm=-4.0, y_mm=75.0, radius_mm=14.0, height_mm=18.0),
         PartSpec("cylinder", x_mm=5.0, y_mm=125.0, radius_mm=15.0, height_mm=20.0, slope_deg=25.0, slope_dir_deg=40.0)]


@pytest.fixture(scope="module")
def rig():
    calib = paper_calibration(image_size=(376, 240), mm_per_px=0.42, mm_per_count=1.0 / CPM)
    frames = [(frame, encoder) for _, encoder, frame, _ in
              scan_frames(calib, PARTS, BeltMotion(speed_mm_s=45.0, wobble=0.0), fps=40.0, start_count=START)]
    return Calibration.from_dict(calib), frames


def windows(pipeline):
    pad = pipeline.min_padding_counts + 10
    return [(START + int(p.bounds()[2] * CPM) - pad, START + int(p.bounds()[3] * CPM) + pad) for p in PARTS]


def test_rows_buffer_keeps_views_and_bounds_its_memory():
    rows = _Rows({"a": ((3,), np.float64), "n": ((), np.int64)})
    held, most = [], 0
    for i in range(3000):
        rows.append(a=np.full(3, float(i)), n=i)
        if i % 7 == 0:
            rows.drop_first(int((i * 37) % 11))    # drops of 0..10 rows, now and then
        most = max(most, len(rows))
        # memory follows what is kept: never more than twice the most ever kept (or the minimum)
        assert rows._cap <= max(_Rows.MIN_CAPACITY, 2 * most)
        n = rows.view("n")
        assert np.array_equal(n, np.arange(i - len(rows) + 1, i + 1))    # consecutive, in order, the newest last
        assert np.array_equal(rows.view("a")[:, 1], n.astype(np.float64))
        if i % 97 == 0:
            held.append((n, n.copy()))
    # every view handed out still reads what it read (rows are written past the end; a copy is a new array)
    assert all(np.array_equal(view, copy) for view, copy in held)
    with pytest.raises(ValueError):
        rows.view("a")[0, 0] = 1.0                       # read-only: no consumer can change the builder's rows
    rows.drop_first(10 ** 6)
    assert len(rows) == 0 and rows._cap == _Rows.MIN_CAPACITY   # emptied: back to the smallest buffer


def test_drop_before_frees_what_the_per_row_rule_freed_and_views_stay(rig):
    calibration, frames = rig
    pipeline = LaserPipeline(calibration)
    b = pipeline.builder
    held = []
    dropped_total = 0
    for n, (frame, encoder) in enumerate(frames):
        b.add_frame(frame, encoder)
        if n % 25 == 24:
            encoders, ys, zs = b.profile_spans()
            held.append(((encoders, ys, zs), (encoders.copy(), ys.copy(), zs.copy())))
            y_mm = b.y_of_encoder(encoder - 60)
            # the rule before issue 16: drop rows from the front while none of their cells reaches y_mm
            expect = 0
            while expect < len(ys) and not np.any(ys[expect] >= y_mm):
                expect += 1
            kept = encoders[expect:].tolist()
            assert b.drop_before(y_mm) == expect
            assert b.encoders == kept
            assert np.array_equal(b.profile_spans()[1], ys[expect:], equal_nan=True)
            dropped_total += expect
    assert dropped_total > len(frames) // 2                        # it did free most of them on the way
    for views, copies in held:
        for view, copy in zip(views, copies):
            assert np.array_equal(view, copy, equal_nan=view.dtype.kind == "f")


def test_cuts_with_profiles_forgotten_are_the_cuts_of_a_builder_that_kept_all(rig):
    calibration, frames = rig
    keeps_all, forgets = LaserPipeline(calibration), LaserPipeline(calibration)
    for frame, encoder in frames:
        keeps_all.add_frame(frame, encoder)
    pending = sorted(windows(forgets))
    delay = forgets.ready_delay_counts + 5
    cuts, forgotten = [], 0
    for n, (frame, encoder) in enumerate(frames):
        forgets.add_frame(frame, encoder)
        while pending and encoder > pending[0][1] + delay:
            start, end = pending.pop(0)
            cuts.append(((start, end), forgets.cut(start, end)))
        if n % 10 == 9:                                            # as the daemon's processing loop does
            forgotten += forgets.forget_before(min([w[0] for w in pending] + [encoder]))
    cuts += [((start, end), forgets.cut(start, end)) for start, end in pending]    # the scan's end closes the last
    assert forgotten > 40 and len(forgets.builder.encoders) == len(frames) - forgotten   # cuts ran without them
    assert [len(c) for _, c in cuts] == [1, 1, 1]
    for (start, end), got in cuts:
        want = keeps_all.cut(start, end)
        assert len(got) == len(want)
        for (rec_a, patch_a, meta_a), (rec_b, patch_b, meta_b) in zip(got, want):
            assert rec_a == rec_b and meta_a == meta_b
            assert np.array_equal(patch_a, patch_b, equal_nan=True)

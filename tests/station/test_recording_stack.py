"""The stack frame format (frames.npy, issue 16): round trip, a crash's truncated file, a corrupt header, old
formats beside it, and a replay through the station giving the same parts as the PNG recording."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import TOKEN  # noqa: E402

from stripeline.edge import framestack  # noqa: E402
from stripeline.edge.camera.replay import RecordingSource  # noqa: E402
from stripeline.edge.daemon.config import StationConfig  # noqa: E402
from stripeline.edge.daemon.station import Station  # noqa: E402
from stripeline.edge.errors import RecordingError  # noqa: E402
from stripeline.edge.recording import Recording, RecordingWriter, copy_as_stack  # noqa: E402


def frames_of(n, dtype=np.uint8, shape=(12, 16), seed=1):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, np.iinfo(dtype).max, shape, dtype=dtype) for _ in range(n)]


def record(root, frames, **kw):
    writer = RecordingWriter(root, meta={"laser_channel": "red"}, frame_format="stack", **kw)
    for i, f in enumerate(frames):
        writer.write(f, 1000 * i, 100 + 4 * i)
    return writer


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_stack_round_trip_is_exact_zero_copy_and_a_plain_npy(tmp_path, dtype):
    frames = frames_of(7, dtype)
    record(tmp_path, frames).close()
    assert not (tmp_path / "frames").exists()
    stack = tmp_path / "frames.npy"
    # closed: exactly (N, H, W) after the header, the pre-allocated tail trimmed
    assert stack.stat().st_size == framestack.HEADER_BYTES + 7 * frames[0].nbytes
    plain = np.load(stack, mmap_mode="r")
    assert plain.shape == (7, 12, 16) and plain.dtype == dtype
    rec = Recording(tmp_path)
    got = [image for _, image in rec.iter_frames()]
    assert len(got) == 7 and all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(got, frames))
    assert [r.encoder for r in rec.records] == [100 + 4 * i for i in range(7)]
    first = rec.load_frame(0)
    assert isinstance(first.base, np.memmap) or isinstance(first, np.memmap)     # a slice of the map, not a copy
    with pytest.raises(ValueError):
        first[0, 0] = 1                                                         # read-only: the recording is safe


def test_a_colour_frame_is_stacked_as_its_laser_channel(tmp_path):
    bgr = np.stack([np.full((6, 8), v, np.uint8) for v in (10, 20, 30)], axis=2)
    with RecordingWriter(tmp_path, meta={"laser_channel": "green"}, frame_format="stack") as w:
        w.write(bgr, 0, 0)
        with pytest.raises(RecordingError, match="one recording holds one frame size"):
            w.write(np.zeros((6, 9), np.uint8), 1000, 4)
    assert np.array_equal(Recording(tmp_path).load_frame(0), np.full((6, 8), 20, np.uint8))


def test_a_crash_before_close_keeps_every_logged_frame(tmp_path, monkeypatch):
    monkeypatch.setattr(framestack, "CHUNK_BYTES", 3 * 12 * 16)       # grow every 3 frames
    frames = frames_of(8)
    writer = record(tmp_path, frames)
    writer._log.flush()          # no close(): the header names 9 allocated frames, frames.csv 8 written ones
    assert framestack.read_header(tmp_path / "frames.npy")[0] == 9
    rec = Recording(tmp_path)
    assert len(rec) == 8 and rec.warnings == []
    assert all(np.array_equal(a, b) for (_, a), b in zip(rec.iter_frames(), frames))
    writer.close()               # (the test's own descriptors)


def test_a_truncated_stack_keeps_its_complete_frames_and_says_so(tmp_path):
    frames = frames_of(6)
    record(tmp_path, frames).close()
    stack = tmp_path / "frames.npy"
    with stack.open("r+b") as handle:             # cut in the middle of frame 4 (a crash, a copy cut short)
        handle.truncate(framestack.HEADER_BYTES + 4 * frames[0].nbytes + 50)
    source = RecordingSource(tmp_path, pace="fast")
    assert len(source.recording) == 4
    assert len(source.warnings) == 1 and "holds only 4 complete" in source.warnings[0] and "6 frames" in source.warnings[0]
    got = [f.image for f in source.frames(__import__("threading").Event())]
    assert len(got) == 4 and all(np.array_equal(a, b) for a, b in zip(got, frames))
    with stack.open("r+b") as handle:
        handle.truncate(framestack.HEADER_BYTES + 10)
    with pytest.raises(RecordingError, match="no complete frame: nothing to replay"):
        Recording(tmp_path)


@pytest.mark.parametrize("damage, message", [
    (lambda raw: b"GARBAGE!" + raw[8:], "not a stripeline frame stack"),
    (lambda raw: raw[:8] + (200).to_bytes(2, "little") + raw[10:], "header length 200"),
    (lambda raw: raw.replace(b"'|u1'", b"'<f8'"), r"pixel type '<f8'"),
    (lambda raw: raw.replace(b"False", b"True "), "C order"),
    (lambda raw: raw.replace(b"(5, 12, 16)", b"(5, 192)   "), r"shape must be \(frames, height, width\)"),
    (lambda raw: raw.replace(b"(5, 12, 16)", b"(5, 0, 16) "), "out of range"),
    (lambda raw: raw.replace(b"'shape'", b"'shape\xff"), "not a readable .npy dictionary"),
    (lambda raw: raw[:40], "not a stripeline frame stack"),
])
def test_a_corrupt_header_is_refused_with_a_clear_message(tmp_path, damage, message):
    record(tmp_path, frames_of(5)).close()
    stack = tmp_path / "frames.npy"
    raw = stack.read_bytes()
    header = damage(raw[:framestack.HEADER_BYTES])
    # a header cut short is a file cut short (nothing after it)
    stack.write_bytes(header + raw[framestack.HEADER_BYTES:] if len(header) == framestack.HEADER_BYTES else header)
    with pytest.raises(RecordingError, match=message) as info:
        Recording(tmp_path)
    assert "frames.npy" in str(info.value) and "record again" in str(info.value)


def test_old_formats_still_read_and_the_writer_refuses_a_bad_frame(tmp_path):
    frames = frames_of(4)
    for fmt in ("png", "npy"):
        with RecordingWriter(tmp_path / fmt, frame_format=fmt) as w:
            for i, f in enumerate(frames):
                w.write(f, 1000 * i, 4 * i)
        rec = Recording(tmp_path / fmt)
        assert rec.stack is None and all(np.array_equal(a, b) for (_, a), b in zip(rec.iter_frames(), frames))
    with RecordingWriter(tmp_path / "bad", frame_format="stack") as w:
        with pytest.raises(RecordingError, match="2-D uint8 or uint16"):
            w.write(np.zeros((4, 4), np.float32), 0, 0)


def to_stack(src, dst):
    assert copy_as_stack(src, dst) == len(Recording(src))
    assert not (dst / "frames").exists() and (dst / "frames.csv").read_bytes() == (src / "frames.csv").read_bytes()


def run_parts(tmp_path, scan_dir, port):
    cfg = StationConfig.from_dict({
        "station": "stack1", "calibration": str(scan_dir / "calibration.json"), "store": str(tmp_path / "p.sqlite"),
        "camera": {"source": "recording", "path": str(scan_dir), "pace": "fast"},
        "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "token": TOKEN}})
    with Station(cfg) as station:
        assert station.daemon.finished.wait(120), "the replay did not finish"
        c = station.daemon.counters
        assert c.frames_processed == c.frames_captured and c.dropped_processing == 0
        return [r.record for r in station.daemon.results], c.frames_processed


def test_replay_of_a_stack_gives_the_parts_of_its_png_recording(tmp_path):
    from stripeline.sim.laser_scene import BeltMotion, paper_calibration, paper_parts, write_scan

    png = tmp_path / "png"
    truth = write_scan(png, paper_calibration(image_size=(376, 240), mm_per_px=0.42), paper_parts(extras=False)[:3],
                       BeltMotion(speed_mm_s=80, wobble=0.3))
    to_stack(png, tmp_path / "stack")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    want, frames_png = run_parts(tmp_path / "a", png, 17581)
    got, frames_stack = run_parts(tmp_path / "b", tmp_path / "stack", 17582)
    assert frames_stack == frames_png == len(Recording(png))
    assert [p["class"] for p in want] == [p["class"] for p in truth["parts"][:3]]
    skip = {"t", "boot_id", "uid", "id"}        # the wall clock and the run's identity; every measurement must match
    for a, b in zip(want, got):
        assert {k: v for k, v in a.items() if k not in skip} == {k: v for k, v in b.items() if k not in skip}
    assert len(want) == len(got) == 3


def test_offline_replay_of_a_stack_writes_the_scan_of_its_png_recording(tmp_path):
    import json

    from stripeline.edge.replay import replay
    from stripeline.sim.laser_scene import BeltMotion, paper_calibration, paper_parts, write_scan

    png = tmp_path / "png"
    write_scan(png, paper_calibration(image_size=(376, 240), mm_per_px=0.42), paper_parts(extras=False)[:2],
               BeltMotion(speed_mm_s=80, wobble=0.3))
    to_stack(png, tmp_path / "stack")
    replay(png, tmp_path / "out_png", progress=False)
    replay(tmp_path / "stack", tmp_path / "out_stack", progress=False)
    a = json.loads((tmp_path / "out_png" / "scan.json").read_text())
    b = json.loads((tmp_path / "out_stack" / "scan.json").read_text())
    assert a["parts"] and [p["class"] for p in a["parts"]] == [p["class"] for p in b["parts"]]
    assert json.dumps(a["parts"], sort_keys=True) == json.dumps(b["parts"], sort_keys=True)


def test_a_stacked_copy_keeps_the_colour_shots_and_refuses_an_existing_folder(tmp_path):
    frames = frames_of(3)
    with RecordingWriter(tmp_path / "src", meta={"laser_channel": "red"}) as w:
        for i, f in enumerate(frames):
            w.write(f, 1000 * i, 4 * i)
        shot = np.random.default_rng(2).integers(0, 255, (8, 10, 3), dtype=np.uint8)
        w.write_colour(shot, 1500, 6)
    assert copy_as_stack(tmp_path / "src", tmp_path / "dst") == 3
    rec = Recording(tmp_path / "dst")
    assert rec.stack is not None and all(np.array_equal(a, b) for (_, a), b in zip(rec.iter_frames(), frames))
    assert np.array_equal(rec.load_colour(0), shot) and rec.colour_records[0].encoder == 6
    with pytest.raises(RecordingError, match="already exists"):
        copy_as_stack(tmp_path / "src", tmp_path / "dst")

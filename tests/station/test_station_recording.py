"""The recording loader against bad files (issue 12 items 11-12) and its fast frame format (issue 16)."""

import json

import numpy as np
import pytest

from stripeline.edge.errors import RecordingError
from stripeline.edge.recording import Recording, RecordingWriter


def small_recording(root, n=5, frame_format="png", step=4):
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 255, (12, 16), dtype=np.uint8) for _ in range(n)]
    with RecordingWriter(root, meta={"laser_channel": "red"}, frame_format=frame_format) as w:
        for i, f in enumerate(frames):
            w.write(f, 1000 * i, 100 + step * i)
    return frames


def write_log(root, rows):
    (root / "frames.csv").write_bytes(b"index,t_us,encoder\n" + b"\n".join(rows) + b"\n")


def test_invalid_utf8_in_the_frame_log_names_the_file_and_row(tmp_path):
    small_recording(tmp_path)
    write_log(tmp_path, [b"0,0,100", b"1,1000,104", b"2,2000,10\xff8"])
    with pytest.raises(RecordingError, match=r"frames\.csv: row 4: not UTF-8"):
        Recording(tmp_path)


def test_invalid_utf8_in_the_metadata_names_the_file(tmp_path):
    small_recording(tmp_path)
    (tmp_path / "recording.json").write_bytes(b'{"laser_channel": "r\xc3\x28d"}')
    with pytest.raises(RecordingError, match=r"recording\.json.*UTF-8"):
        Recording(tmp_path)


@pytest.mark.parametrize("value", [b"1000000000000", b"1" + b"0" * 30, b"1e30", b"1e12", b"12_000", b"nan", b"4.0"])
def test_an_absurd_or_malformed_encoder_value_is_refused_with_its_row(tmp_path, value):
    small_recording(tmp_path)
    write_log(tmp_path, [b"0,0,100", b"1,1000,104", b"2,2000," + value, b"3,3000,112"])
    with pytest.raises(RecordingError, match="row 4"):
        Recording(tmp_path)


def test_a_jump_between_two_frames_is_bounded_but_a_gap_of_missing_rows_is_not_refused(tmp_path):
    small_recording(tmp_path)
    write_log(tmp_path, [b"0,0,100", b"1,1000,104", b"22,22000,184", b"23,23000,188"])   # 20 rows missing
    assert [r.encoder for r in Recording(tmp_path).records] == [100, 104, 184, 188]
    write_log(tmp_path, [b"0,0,100", b"1,1000,104", b"2,2000,5000000"])
    with pytest.raises(RecordingError, match="row 4: encoder jumps"):
        Recording(tmp_path)


def test_npy_frames_read_back_exactly_and_png_recordings_still_read(tmp_path):
    npy = small_recording(tmp_path / "npy", frame_format="npy")
    png = small_recording(tmp_path / "png", frame_format="png")
    assert sorted(p.suffix for p in (tmp_path / "npy" / "frames").iterdir()) == [".npy"] * 5
    for root, frames in ((tmp_path / "npy", npy), (tmp_path / "png", png)):
        rec = Recording(root)
        got = [image for _, image in rec.iter_frames()]
        assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(got, frames))


def test_a_bad_npy_frame_is_named(tmp_path):
    small_recording(tmp_path, frame_format="npy")
    np.save(tmp_path / "frames" / "000002.npy", np.zeros((3, 4, 5), np.float64))
    rec = Recording(tmp_path)
    with pytest.raises(RecordingError, match=r"000002\.npy.*2-D uint8 or uint16"):
        rec.load_frame(2)
    (tmp_path / "frames" / "000003.npy").write_bytes(b"garbage")
    with pytest.raises(RecordingError, match=r"000003\.npy.*not a readable \.npy"):
        rec.load_frame(3)
    with pytest.raises(RecordingError, match="frame format"):
        RecordingWriter(tmp_path / "x", frame_format="jpeg")

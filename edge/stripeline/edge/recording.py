"""Scan recordings on disk (docs/recording.md): frames, their encoder log and the calibration, read and written.

Layout of a recording directory DIR:
    DIR/frames/000000.png ...   one image per frame (8- or 16-bit grey, or colour: the laser's channel is used)
    DIR/frames.csv              header `index,t_us,encoder`, one row per frame
    DIR/calibration.json        see stripeline.calibration
    DIR/recording.json          optional metadata: {"laser_channel": "red"|"green"|"blue", "source": ..., ...}
    DIR/truth.json              optional ground truth written by the renderers (never read by the pipeline)
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import RecordingError
from .files import read_json

CSV_HEADER = ["index", "t_us", "encoder"]
CHANNELS_BGR = {"blue": 0, "green": 1, "red": 2}


@dataclass(frozen=True)
class FrameRecord:
    index: int
    t_us: int
    encoder: int


class Recording:
    """A scan recording opened for reading; the frame log is validated on open, images on access."""

    def __init__(self, root) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise RecordingError(f"{self.root}: recording directory not found")
        self.meta = self._read_meta()
        laser = self.meta.get("laser_channel", "red")
        if laser not in CHANNELS_BGR:
            raise RecordingError(f"{self.root / 'recording.json'}: 'laser_channel' must be red, green or blue, got {laser!r}")
        self.laser_channel = laser
        self.records = self._read_log()

    @property
    def calibration_path(self) -> Path:
        return self.root / "calibration.json"

    def frame_path(self, index: int) -> Path:
        return self.root / "frames" / f"{index:06d}.png"

    def __len__(self) -> int:
        return len(self.records)

    def load_frame(self, position: int) -> np.ndarray:
        """The frame at `position` in the log as a 2-D uint8 or uint16 array (the laser channel for colour)."""
        record = self.records[position]
        path = self.frame_path(record.index)
        if not path.is_file():
            raise RecordingError(f"{path}: frame {record.index} (frames.csv row {position + 2}) is missing")
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise RecordingError(f"{path}: frame {record.index} (frames.csv row {position + 2}) is not a readable PNG")
        return to_laser_image(image, self.laser_channel)

    def iter_frames(self):
        """(FrameRecord, image) for every frame, in log order; every frame must have the first one's size and depth."""
        first = None
        for position, record in enumerate(self.records):
            image = self.load_frame(position)
            if first is None:
                first = image
            elif image.shape != first.shape or image.dtype != first.dtype:
                # frames are reconstructed in stacks: a stray 16-bit or resized frame would be cast or refused later
                raise RecordingError(f"{self.frame_path(record.index)}: frame {record.index} is {image.shape} {image.dtype}, "
                                     f"earlier frames are {first.shape} {first.dtype}")
            yield record, image

    def truth(self) -> dict | None:
        """The renderer's truth.json, if the recording has one."""
        path = self.root / "truth.json"
        return read_json(path, RecordingError, "truth file") if path.is_file() else None

    def _read_meta(self) -> dict:
        path = self.root / "recording.json"
        if not path.is_file():
            return {}
        meta = read_json(path, RecordingError, "recording metadata file")
        if not isinstance(meta, dict):
            raise RecordingError(f"{path}: expected a JSON object")
        return meta

    def _read_log(self) -> list[FrameRecord]:
        path = self.root / "frames.csv"
        if not path.is_file():
            raise RecordingError(f"{path}: frame log missing; a recording needs frames.csv with header {','.join(CSV_HEADER)}")
        records: list[FrameRecord] = []
        with path.open(newline="") as handle:
            reader = csv.reader(handle)
            header = next(reader, None)
            if [h.strip() for h in (header or [])] != CSV_HEADER:
                raise RecordingError(f"{path}: row 1: header must be {','.join(CSV_HEADER)}, got {','.join(header or [])!r}")
            for row_number, row in enumerate(reader, start=2):
                if not row or all(not cell.strip() for cell in row):
                    continue
                if len(row) != 3:
                    raise RecordingError(f"{path}: row {row_number}: expected 3 values (index,t_us,encoder), got {len(row)}")
                try:
                    index, t_us, encoder = (int(cell) for cell in row)
                except ValueError:
                    raise RecordingError(f"{path}: row {row_number}: values must be whole numbers, got {','.join(row)!r}") from None
                if records:
                    previous = records[-1]
                    if index <= previous.index:
                        raise RecordingError(f"{path}: row {row_number}: frame index {index} does not increase (previous {previous.index})")
                    if t_us < previous.t_us:
                        raise RecordingError(f"{path}: row {row_number}: time runs backwards ({t_us} us after {previous.t_us} us)")
                    if encoder < previous.encoder:
                        raise RecordingError(
                            f"{path}: row {row_number}: encoder counts run backwards ({encoder} after {previous.encoder}); "
                            f"check the encoder wiring or direction")
                records.append(FrameRecord(index, t_us, encoder))
        if not records:
            raise RecordingError(f"{path}: no frames listed")
        return records


def to_laser_image(image: np.ndarray, laser_channel: str = "red") -> np.ndarray:
    """A decoded PNG (grey, grey+alpha, BGR or BGRA) -> the 2-D image of the laser's channel."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 2:
        return image[:, :, 0]
    if image.ndim == 3 and image.shape[2] in (3, 4):
        return np.ascontiguousarray(image[:, :, CHANNELS_BGR[laser_channel]])
    raise RecordingError(f"unsupported image layout {image.shape}")


class RecordingWriter:
    """Writes a recording frame by frame; the log is flushed per frame so a crash keeps what was written."""

    def __init__(self, root, calibration: dict | None = None, meta: dict | None = None) -> None:
        self.root = Path(root)
        (self.root / "frames").mkdir(parents=True, exist_ok=True)
        self._log = (self.root / "frames.csv").open("w", newline="")
        self._csv = csv.writer(self._log)
        self._csv.writerow(CSV_HEADER)
        self._next_index = 0
        if calibration is not None:
            (self.root / "calibration.json").write_text(json.dumps(calibration, indent=2) + "\n")
        if meta is not None:
            (self.root / "recording.json").write_text(json.dumps(meta, indent=2) + "\n")

    def write(self, image: np.ndarray, t_us: int, encoder: int) -> int:
        index = self._next_index
        path = self.root / "frames" / f"{index:06d}.png"
        if not cv2.imwrite(str(path), image):
            raise RecordingError(f"{path}: could not write the frame (disk full or not writable?)")
        self._csv.writerow([index, int(t_us), int(encoder)])
        self._log.flush()
        self._next_index += 1
        return index

    def write_truth(self, truth: dict) -> None:
        (self.root / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")

    def close(self) -> None:
        self._log.close()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

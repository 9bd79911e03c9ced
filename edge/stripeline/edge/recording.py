"""Scan recordings on disk (docs/recording.md): frames, their encoder log and the calibration, read and written.

Layout of a recording directory DIR:
    DIR/frames/000000.png ...   one image per frame (8- or 16-bit grey, or colour: the laser's channel is used),
                                or 000000.npy (a raw 2-D uint8/uint16 array: ~20x faster to read than a PNG,
                                ~10x bigger on disk); a frame's .npy is read when there, else its .png
    DIR/frames.npy              or all frames in one (N, H, W) stack (framestack.py): read as zero-copy slices of
                                a memory map, the fastest; used instead of frames/ when there
    DIR/frames.csv              header `index,t_us,encoder`, one row per frame
    DIR/calibration.json        see stripeline.calibration
    DIR/recording.json          optional metadata: {"laser_channel": "red"|"green"|"blue", "source": ..., ...}
    DIR/truth.json              optional ground truth written by the renderers (never read by the pipeline)
    DIR/colour/000000.png ...   optional: the colour head's shots (8-bit colour PNG, one per CAPTURE)
    DIR/colour.csv              header `index,t_us,count`: each shot's time and the CAPTURE event's count
"""

from __future__ import annotations

import csv
import json
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import RecordingError
from .files import read_json
from .framestack import STACK_NAME, FrameStack, StackWriter

CSV_HEADER = ["index", "t_us", "encoder"]
COLOUR_HEADER = ["index", "t_us", "count"]
FRAME_FORMATS = ("png", "npy", "stack")
MAX_LOG_BYTES = 1 << 30          # frames.csv: ~25 bytes a row, so 40 million frames (~6 days at 81 fps)
# Counts are used as float64 map coordinates: beyond 2**53 they are no longer exact (and 1e30 is no count).
MAX_ENCODER = 2 ** 53
# no step back is tolerated: a count that runs backwards is wiring or direction (tests/test_formats.py)
BACKLASH_COUNTS = 0
# A frame more than this many counts after the one before is a corrupted value, not a belt that moved:
# the map between the two would be allocated for nothing (1e12 counts is terabytes of map rows)
MAX_STEP_COUNTS = 100_000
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
        self.warnings: list[str] = []
        self.stack = None
        if self.stack_path.is_file():
            self.stack = FrameStack(self.stack_path, len(self.records))
            if self.stack.warning:
                if not self.stack.complete:
                    raise RecordingError(f"{self.stack_path}: frames.csv lists {len(self.records)} frames but the stack "
                                         f"holds no complete frame: nothing to replay; record again")
                self.warnings.append(self.stack.warning)
                self.records = self.records[:self.stack.complete]
        # the colour head's shots, when the session had one (docs/recording.md)
        colour_log = self.root / "colour.csv"
        self.colour_records = self._read_log(colour_log, COLOUR_HEADER) if colour_log.is_file() else []

    @property
    def calibration_path(self) -> Path:
        return self.root / "calibration.json"

    @property
    def stack_path(self) -> Path:
        return self.root / STACK_NAME

    def frame_path(self, index: int) -> Path:
        """The frame's file: the stack when the recording has one, else its .npy when there, else its .png."""
        if self.stack is not None:
            return self.stack_path
        npy = self.root / "frames" / f"{index:06d}.npy"
        return npy if npy.is_file() else self.root / "frames" / f"{index:06d}.png"

    def __len__(self) -> int:
        return len(self.records)

    def load_frame(self, position: int) -> np.ndarray:
        """The frame at `position` in the log as a 2-D uint8 or uint16 array (the laser channel for colour)."""
        record = self.records[position]
        if self.stack is not None:
            return self.stack[position]      # slot k holds the k-th logged frame
        path = self.frame_path(record.index)
        if not path.is_file():
            raise RecordingError(f"{path}: frame {record.index} (frames.csv row {position + 2}) is missing")
        if path.suffix == ".npy":
            return _load_npy(path, f"frame {record.index} (frames.csv row {position + 2})")
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise RecordingError(f"{path}: frame {record.index} (frames.csv row {position + 2}) is not a readable PNG")
        return to_laser_image(image, self.laser_channel)

    def colour_path(self, index: int) -> Path:
        return self.root / "colour" / f"{index:06d}.png"

    def load_colour(self, position: int) -> np.ndarray:
        """The colour shot at `position` in colour.csv as an H x W x 3 uint8 RGB array."""
        record = self.colour_records[position]
        path = self.colour_path(record.index)
        where = f"colour shot {record.index} (colour.csv row {position + 2})"
        if not path.is_file():
            raise RecordingError(f"{path}: {where} is missing")
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)      # 8-bit BGR whatever the PNG held
        if image is None:
            raise RecordingError(f"{path}: {where} is not a readable PNG")
        return np.ascontiguousarray(image[:, :, ::-1])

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

    def _read_log(self, path: Path | None = None, header: list[str] = CSV_HEADER) -> list[FrameRecord]:
        path = self.root / "frames.csv" if path is None else path
        if not path.is_file():
            raise RecordingError(f"{path}: frame log missing; a recording needs frames.csv with header {','.join(CSV_HEADER)}")
        if path.stat().st_size > MAX_LOG_BYTES:
            raise RecordingError(f"{path}: {path.stat().st_size} bytes is too big for a frame log (at most {MAX_LOG_BYTES})")
        records: list[FrameRecord] = []
        with path.open("rb") as handle:
            lines = handle.read(MAX_LOG_BYTES + 1).splitlines()
        for row_number, raw in enumerate(lines, start=1):
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise RecordingError(f"{path}: row {row_number}: not UTF-8 text (byte {exc.start} of the row); "
                                     f"{path.name} is plain text: {','.join(header)}") from None
            row = next(csv.reader([line]), [])
            if row_number == 1:
                if [h.strip() for h in row] != header:
                    raise RecordingError(f"{path}: row 1: header must be {','.join(header)}, got {line!r}")
                continue
            if not row or all(not cell.strip() for cell in row):
                continue
            records.append(_check_row(path, row_number, row, records[-1] if records else None, header))
        if not lines:
            raise RecordingError(f"{path}: row 1: header must be {','.join(header)}, got an empty file")
        if not records:
            raise RecordingError(f"{path}: no frames listed")
        return records


def _check_row(path: Path, row_number: int, row: list[str], previous: FrameRecord | None,
               header: list[str] = CSV_HEADER) -> FrameRecord:
    """One frames.csv (or colour.csv) row as a FrameRecord: three whole numbers in range, in order after `previous`."""
    where = f"{path}: row {row_number}"
    if len(row) != 3:
        raise RecordingError(f"{where}: expected 3 values ({','.join(header)}), got {len(row)}")
    values = []
    for name, cell in zip(header, row):
        text = cell.strip()
        # int() also takes '1_000' and 200-digit numbers: only plain digits, and few enough of them
        if not (text.isascii() and text.lstrip("-").isdigit() and len(text) <= 20):
            raise RecordingError(f"{where}: values must be whole numbers; '{name}' is {cell!r}")
        values.append(int(text))
    index, t_us, encoder = values
    if not 0 <= index < 10 ** 9:
        raise RecordingError(f"{where}: frame index {index} out of range 0..999999999")
    if not 0 <= t_us < 2 ** 63:
        raise RecordingError(f"{where}: t_us {t_us} out of range (microseconds, 0 .. 2**63-1)")
    if abs(encoder) > MAX_ENCODER:
        raise RecordingError(f"{where}: encoder {encoder} out of range (|count| <= 2**53); a corrupted value?")
    if previous is not None:
        if index <= previous.index:
            raise RecordingError(f"{where}: frame index {index} does not increase (previous {previous.index})")
        if t_us < previous.t_us:
            raise RecordingError(f"{where}: time runs backwards ({t_us} us after {previous.t_us} us)")
        step = encoder - previous.encoder
        if step < -BACKLASH_COUNTS:
            raise RecordingError(
                f"{where}: encoder counts run backwards ({encoder} after {previous.encoder}); "
                f"check the encoder wiring or direction")
        if step > MAX_STEP_COUNTS:
            raise RecordingError(
                f"{where}: encoder jumps {step} counts from one frame to the next (at most {MAX_STEP_COUNTS}): "
                f"a corrupted value? split the recording where the belt really ran unseen")
    return FrameRecord(index, t_us, encoder)


def _load_npy(path: Path, what: str) -> np.ndarray:
    try:
        image = np.load(path, mmap_mode=None, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise RecordingError(f"{path}: {what} is not a readable .npy frame ({str(exc)[:120]})") from None
    if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
        raise RecordingError(f"{path}: {what} must be a 2-D uint8 or uint16 array, got {image.shape} {image.dtype}")
    return image


def to_laser_image(image: np.ndarray, laser_channel: str = "red") -> np.ndarray:
    """A decoded PNG (grey, grey+alpha, BGR or BGRA) -> the 2-D image of the laser's channel."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 2:
        return image[:, :, 0]
    if image.ndim == 3 and image.shape[2] in (3, 4):
        return np.ascontiguousarray(image[:, :, CHANNELS_BGR[laser_channel]])
    raise RecordingError(f"unsupported image layout {image.shape}")


def copy_as_stack(src, dst) -> int:
    """A copy of the recording `src` in `dst` with its frames in one frames.npy stack; the logs, calibration,
    metadata, truth and colour shots copied unchanged. Returns the frames written."""
    import shutil

    recording, dst = Recording(src), Path(dst)
    if dst.exists():
        raise RecordingError(f"{dst}: already exists; give a new folder for the stacked copy")
    dst.mkdir(parents=True)
    writer = StackWriter(dst / STACK_NAME)
    try:
        for _, image in recording.iter_frames():
            writer.write(image)
    finally:
        writer.close()
    # the log as read: a stack cut short upstream keeps only its complete frames' rows
    with (dst / "frames.csv").open("w", newline="") as handle:
        out = csv.writer(handle)
        out.writerow(CSV_HEADER)
        out.writerows([r.index, r.t_us, r.encoder] for r in recording.records)
    for name in ("calibration.json", "recording.json", "truth.json", "colour.csv"):
        if (recording.root / name).is_file():
            shutil.copy(recording.root / name, dst / name)
    if (recording.root / "colour").is_dir() and recording.colour_records:
        shutil.copytree(recording.root / "colour", dst / "colour")
    return writer.count


class RecordingWriter:
    """Writes a recording frame by frame; the log is flushed per frame so a crash keeps what was written."""

    def __init__(self, root, calibration: dict | None = None, meta: dict | None = None, *,
                 frame_format: str = "png") -> None:
        if frame_format not in FRAME_FORMATS:
            raise RecordingError(f"frame format must be one of {', '.join(FRAME_FORMATS)}, got {frame_format!r}")
        self.frame_format = frame_format
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._stack = StackWriter(self.root / STACK_NAME) if frame_format == "stack" else None
        # a stack holds 2-D frames: a colour frame keeps the channel the metadata names (read back as PNGs are)
        laser = (meta or {}).get("laser_channel", "red")
        self._laser = laser if laser in CHANNELS_BGR else "red"
        if self._stack is None:
            (self.root / "frames").mkdir(exist_ok=True)
        self._log = (self.root / "frames.csv").open("w", newline="")
        self._csv = csv.writer(self._log)
        self._csv.writerow(CSV_HEADER)
        self._next_index = 0
        self._colour_log = None          # colour.csv, opened with the first colour shot
        self._next_colour = 0
        self._colour_lock = threading.Lock()
        if calibration is not None:
            (self.root / "calibration.json").write_text(json.dumps(calibration, indent=2) + "\n")
        if meta is not None:
            (self.root / "recording.json").write_text(json.dumps(meta, indent=2) + "\n")

    def write(self, image: np.ndarray, t_us: int, encoder: int) -> int:
        index = self._next_index
        path = self.root / "frames" / f"{index:06d}.{self.frame_format}"
        if self._stack is not None:
            self._stack.write(to_laser_image(np.asarray(image), self._laser))    # before its row: a row always has its frame
        elif self.frame_format == "npy":
            image = to_laser_image(np.asarray(image), self._laser)      # the reader takes 2-D frames only
            try:
                np.save(path, np.ascontiguousarray(image), allow_pickle=False)
            except OSError as exc:
                raise RecordingError(f"{path}: could not write the frame ({exc.strerror}; disk full?)") from None
        elif not cv2.imwrite(str(path), image):
            raise RecordingError(f"{path}: could not write the frame (disk full or not writable?)")
        self._csv.writerow([index, int(t_us), int(encoder)])
        self._log.flush()
        self._next_index += 1
        return index

    def write_colour(self, image: np.ndarray, t_us: int, count: int) -> int:
        """One colour shot (H x W x 3 uint8 RGB) with the CAPTURE count it fired at; thread-safe beside write()."""
        with self._colour_lock:
            if self._colour_log is None:
                (self.root / "colour").mkdir(exist_ok=True)
                self._colour_log = (self.root / "colour.csv").open("w", newline="")
                self._colour_csv = csv.writer(self._colour_log)
                self._colour_csv.writerow(COLOUR_HEADER)
            index = self._next_colour
            image = np.asarray(image)
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise RecordingError(f"a colour shot must be an H x W x 3 uint8 image, got {image.shape} {image.dtype}")
            path = self.root / "colour" / f"{index:06d}.png"
            if not cv2.imwrite(str(path), np.ascontiguousarray(image[:, :, ::-1])):
                raise RecordingError(f"{path}: could not write the colour shot (disk full or not writable?)")
            self._colour_csv.writerow([index, int(t_us), int(count)])
            self._colour_log.flush()
            self._next_colour += 1
            return index

    def write_truth(self, truth: dict) -> None:
        (self.root / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")

    def close(self) -> None:
        if self._stack is not None:
            self._stack.close()
        self._log.close()
        with self._colour_lock:
            if self._colour_log is not None:
                self._colour_log.close()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

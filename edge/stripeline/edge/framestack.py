"""A recording's frames as one stack file, frames.npy of shape (N, H, W): written in pre-allocated chunks, read
as zero-copy slices of a read-only memory map (docs/recording.md, issue 16).

The file is a valid NumPy .npy (np.load(path, mmap_mode="r") reads it) whose header has a fixed length, so the
writer can rewrite the shape in place each time it grows the file by a chunk: after a crash the header names
the allocated frames, frames.csv names the written ones, and the reader keeps the complete frames.
"""

from __future__ import annotations

import ast
import os
from pathlib import Path

import numpy as np

from .errors import RecordingError

STACK_NAME = "frames.npy"
MAGIC = b"\x93NUMPY\x01\x00"
HEADER_BYTES = 128                 # magic + length + dict, padded: fixed so the shape can be rewritten in place
DTYPES = {"|u1": np.uint8, "<u2": np.uint16}
CHUNK_BYTES = 64 << 20             # the file grows by about this much at a time (~180 frames of 752x480)
MAX_SIDE = 1 << 16                 # pixels: no camera is wider or taller


def _header(count: int, height: int, width: int, dtype) -> bytes:
    text = "{'descr': '%s', 'fortran_order': False, 'shape': (%d, %d, %d), }" % (
        np.dtype(dtype).str, count, height, width)
    body = text.ljust(HEADER_BYTES - len(MAGIC) - 2 - 1) + "\n"
    return MAGIC + len(body).to_bytes(2, "little") + body.encode("latin1")


def read_header(path: Path) -> tuple[int, int, int, np.dtype]:
    """(allocated frames, height, width, dtype) from a stack file's header, every field checked."""
    try:
        with path.open("rb") as handle:
            raw = handle.read(HEADER_BYTES)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read the frame stack ({exc.strerror})") from None
    fix = f"; the file is damaged: record again, or delete {path.name} and keep the frames/ folder if it has them"
    if len(raw) < HEADER_BYTES or raw[:len(MAGIC)] != MAGIC:
        raise RecordingError(f"{path}: not a stripeline frame stack (a {HEADER_BYTES}-byte .npy v1.0 header "
                             f"expected){fix}")
    length = int.from_bytes(raw[len(MAGIC):len(MAGIC) + 2], "little")
    if length != HEADER_BYTES - len(MAGIC) - 2:
        raise RecordingError(f"{path}: header length {length}, expected {HEADER_BYTES - len(MAGIC) - 2}{fix}")
    try:
        fields = ast.literal_eval(raw[len(MAGIC) + 2:].decode("latin1").strip())
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        raise RecordingError(f"{path}: header is not a readable .npy dictionary{fix}") from None
    if not isinstance(fields, dict) or set(fields) != {"descr", "fortran_order", "shape"}:
        raise RecordingError(f"{path}: header must hold exactly descr, fortran_order and shape{fix}")
    if fields["descr"] not in DTYPES:
        raise RecordingError(f"{path}: pixel type {fields['descr']!r}; frames must be uint8 (|u1) or uint16 (<u2){fix}")
    if fields["fortran_order"] is not False:
        raise RecordingError(f"{path}: frames must be stored in C order (fortran_order False){fix}")
    shape = fields["shape"]
    if not (isinstance(shape, tuple) and len(shape) == 3 and all(type(v) is int for v in shape)):
        raise RecordingError(f"{path}: shape must be (frames, height, width), got {shape!r}{fix}")
    count, height, width = shape
    if not (0 <= count < 10 ** 9 and 0 < height <= MAX_SIDE and 0 < width <= MAX_SIDE):
        raise RecordingError(f"{path}: shape {shape} out of range (frames 0..999999999, sides 1..{MAX_SIDE}){fix}")
    return count, height, width, np.dtype(DTYPES[fields["descr"]])


class FrameStack:
    """The frames of a stack file for `rows` logged frames: a read-only memory map, slot k = the k-th log row.

    `complete` is how many of those rows have their whole frame in the file; a file cut short (a crash while
    growing it, a copy interrupted) keeps its complete frames and says what was lost in `warning`."""

    def __init__(self, path: Path, rows: int) -> None:
        self.path = path
        allocated, height, width, dtype = read_header(path)
        frame_bytes = height * width * dtype.itemsize
        size = path.stat().st_size
        in_file = max(size - HEADER_BYTES, 0) // frame_bytes
        self.complete = min(rows, allocated, in_file)
        self.warning = None
        if self.complete < rows:
            self.warning = (f"{path}: frames.csv lists {rows} frames but the stack holds only {self.complete} complete "
                            f"ones ({size} bytes, {allocated} allocated in its header): the recording was cut short; "
                            f"the first {self.complete} frames are replayed, the rest of frames.csv is ignored")
        self.shape = (height, width)
        self.dtype = dtype
        self._map = (np.memmap(path, dtype=dtype, mode="r", offset=HEADER_BYTES, shape=(self.complete, height, width))
                     if self.complete else np.zeros((0, height, width), dtype))

    def __getitem__(self, slot: int) -> np.ndarray:
        # a view of the page cache: no copy, no decode; read-only so no stage can scribble on the recording
        return self._map[slot]


class StackWriter:
    """Appends 2-D frames of one size and depth to a stack file, growing it (and its header) a chunk at a time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = None
        self.count = 0
        self._allocated = 0
        self._frame = None          # (height, width, dtype) of the first frame

    def write(self, image: np.ndarray) -> None:
        image = np.ascontiguousarray(image)
        if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
            raise RecordingError(f"{self.path}: a stacked frame must be a 2-D uint8 or uint16 image, got "
                                 f"{image.shape} {image.dtype}")
        if self._frame is None:
            if not (0 < image.shape[0] <= MAX_SIDE and 0 < image.shape[1] <= MAX_SIDE):
                raise RecordingError(f"{self.path}: frame size {image.shape} out of range (sides 1..{MAX_SIDE})")
            self._frame = (image.shape[0], image.shape[1], image.dtype)
            try:
                self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
            except OSError as exc:
                raise RecordingError(f"{self.path}: cannot create the frame stack ({exc.strerror})") from None
        height, width, dtype = self._frame
        if image.shape != (height, width) or image.dtype != dtype:
            raise RecordingError(f"{self.path}: frame {self.count} is {image.shape} {image.dtype}, earlier frames are "
                                 f"{(height, width)} {dtype}: one recording holds one frame size")
        frame_bytes = image.nbytes
        try:
            if self.count == self._allocated:
                self._allocated += max(1, CHUNK_BYTES // frame_bytes)
                os.ftruncate(self._fd, HEADER_BYTES + self._allocated * frame_bytes)
                os.pwrite(self._fd, _header(self._allocated, height, width, dtype), 0)
            os.pwrite(self._fd, memoryview(image).cast("B"), HEADER_BYTES + self.count * frame_bytes)
        except OSError as exc:
            raise RecordingError(f"{self.path}: could not write frame {self.count} ({exc.strerror}; disk full?)") from None
        self.count += 1

    def close(self) -> None:
        """Trim the pre-allocated tail and write the final count: the file is then exactly (N, H, W)."""
        if self._fd is None:
            return
        height, width, dtype = self._frame
        try:
            os.ftruncate(self._fd, HEADER_BYTES + self.count * height * width * np.dtype(dtype).itemsize)
            os.pwrite(self._fd, _header(self.count, height, width, dtype), 0)
        finally:
            os.close(self._fd)
            self._fd = None

"""A camera in another process: frames with their trigger counts over a local stream socket (format and both ends).

A triggered camera's driver on a real station runs beside the daemon, not inside it; this is that boundary for a
camera process (the simulator's, or a vendor SDK's bridge): it serves a Unix socket, the daemon connects. Each
message is a fixed little-endian header and, for a frame, its pixels (uint8, row-major):

    magic b"SLFR" | kind u8 (1 frame, 2 end, 3 heartbeat) | channels u8 (1 or 3) | 2 reserved |
    index u64 | t_us i64 (CLOCK_MONOTONIC, shared by the processes of one machine) | encoder i64 | flags u8
    (bit 0: encoder known) | 1 reserved | height u16 | width u16

A camera that goes away without its end message, or sends nothing (not even a heartbeat) for `silence_s`, is a
camera fault (CameraError), never a silent end of frames. Indices must increase; a jump is frames the camera lost,
counted in `dropped`.
"""

from __future__ import annotations

import os
import socket
import struct
import threading
import time

import numpy as np

from .base import CameraError, CameraSource, Frame

MAGIC = b"SLFR"
HEADER = struct.Struct("<4sBBxxQqqBxHH")
FRAME, END, HEARTBEAT = 1, 2, 3
MAX_SIDE = 8192
HEARTBEAT_S = 0.5            # the sender's beat when it has no frame to send (a stopped belt triggers nothing)


def encode_header(kind: int, *, index: int = 0, t_us: int = 0, encoder: int | None = None,
                  shape: tuple = (0, 0), channels: int = 1) -> bytes:
    h, w = shape
    return HEADER.pack(MAGIC, kind, channels, int(index), int(t_us), 0 if encoder is None else int(encoder),
                       0 if encoder is None else 1, h, w)


class StreamWriter:
    """The camera process's end: serve `path`, take one daemon at a time, send frames in order.

    `send` returns False when no daemon is connected (the frame is lost to it, counted in `unsent`); a beat
    thread sends heartbeats while no frame is sent. Thread-safe."""

    def __init__(self, path, *, heartbeat_s: float = HEARTBEAT_S) -> None:
        self.path = str(path)
        if os.path.exists(self.path):
            os.unlink(self.path)
        self.server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.server.bind(self.path)
        self.server.listen(1)
        self.conn: socket.socket | None = None
        self.sent = 0
        self.unsent = 0
        self._lock = threading.Lock()
        self._last = time.monotonic()
        self._stop = threading.Event()
        self._accepted = threading.Event()
        self.heartbeat_s = heartbeat_s
        self._threads = [threading.Thread(target=self._accept, name="stream-accept", daemon=True),
                         threading.Thread(target=self._beat, name="stream-beat", daemon=True)]
        for t in self._threads:
            t.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            with self._lock:
                if self.conn is not None:
                    self.conn.close()      # a reconnecting daemon takes the camera over
                self.conn = conn
            self._accepted.set()

    def wait_connected(self, timeout: float) -> bool:
        return self._accepted.wait(timeout)

    def _write(self, parts) -> bool:
        with self._lock:
            if self.conn is None:
                return False
            try:
                for p in parts:
                    self.conn.sendall(p)
            except OSError:
                self.conn.close()
                self.conn = None
                return False
            self._last = time.monotonic()
            return True

    def send(self, image: np.ndarray, index: int, t_us: int, encoder: int | None = None) -> bool:
        image = np.ascontiguousarray(image, dtype=np.uint8)
        channels = 1 if image.ndim == 2 else image.shape[2]
        header = encode_header(FRAME, index=index, t_us=t_us, encoder=encoder, shape=image.shape[:2],
                               channels=channels)
        ok = self._write((header, memoryview(image).cast("B")))
        if ok:
            self.sent += 1
        else:
            self.unsent += 1
        return ok

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat_s / 2):
            if time.monotonic() - self._last >= self.heartbeat_s:
                self._write((encode_header(HEARTBEAT),))

    def close(self, *, end: bool = True) -> None:
        """Stop serving; `end` sends the end message first (a clean stop, not a fault at the daemon)."""
        self._stop.set()
        if end:
            self._write((encode_header(END),))
        with self._lock:
            if self.conn is not None:
                self.conn.close()
                self.conn = None
        self.server.close()
        try:
            os.unlink(self.path)
        except OSError:
            pass


class StreamSource(CameraSource):
    """The daemon's end: connect to the camera process's socket at `path` (waiting up to `connect_s` for it to
    appear) and yield its frames. `hardware_triggered`: frame k is MCU trigger k's exposure (the simulator's
    camera; a camera without the trigger wire says False and its frames are paired by time)."""

    def __init__(self, path, *, hardware_triggered: bool = True, silence_s: float = 5.0,
                 connect_s: float = 10.0) -> None:
        self.path = str(path)
        self.hardware_triggered = hardware_triggered
        self.silence_s = float(silence_s)
        self.connect_s = float(connect_s)
        self.dropped = 0           # frames the camera counted but never sent (index gaps)
        self.received = 0
        self.sock: socket.socket | None = None
        self.info = {"source": "stream", "path": self.path, "hardware_triggered": hardware_triggered}
        self.warnings = []

    def _connect(self, stop: threading.Event) -> socket.socket:
        deadline = time.monotonic() + self.connect_s
        while True:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                s.connect(self.path)
                s.settimeout(0.1)          # to look at `stop` and the silence clock between reads
                return s
            except OSError as exc:
                s.close()
                if stop.is_set() or time.monotonic() > deadline:
                    raise CameraError(f"camera stream {self.path}: cannot connect ({exc.strerror or exc}) within "
                                      f"{self.connect_s:g} s: is the camera process running?") from None
                stop.wait(0.05)

    def _read_exact(self, view: memoryview, stop: threading.Event) -> bool:
        """Fill `view`; False if `stop` was set first. EOF or silence is a CameraError."""
        got, n = 0, len(view)
        last = time.monotonic()
        while got < n:
            if stop.is_set():
                return False
            try:
                k = self.sock.recv_into(view[got:])
            except socket.timeout:
                if time.monotonic() - last > self.silence_s:
                    raise CameraError(f"camera stream {self.path}: nothing (not even a heartbeat) for "
                                      f"{self.silence_s:g} s: the camera process hangs; restart it") from None
                continue
            except OSError as exc:
                raise CameraError(f"camera stream {self.path}: read failed ({exc.strerror or exc}): the camera "
                                  f"process died?") from None
            if k == 0:
                raise CameraError(f"camera stream {self.path}: closed without its end message after "
                                  f"{self.received} frames: the camera process died; restart it")
            got += k
            last = time.monotonic()
        return True

    def frames(self, stop: threading.Event):
        self.sock = self._connect(stop)
        head = bytearray(HEADER.size)
        last_index = None
        try:
            while True:
                if not self._read_exact(memoryview(head), stop):
                    return
                magic, kind, channels, index, t_us, encoder, flags, h, w = HEADER.unpack(head)
                if magic != MAGIC:
                    raise CameraError(f"camera stream {self.path}: bad message start {bytes(magic)!r} (want {MAGIC!r}) "
                                      f"after {self.received} frames: not a stripeline camera stream, or out of step")
                if kind == HEARTBEAT:
                    continue
                if kind == END:
                    return
                if kind != FRAME:
                    raise CameraError(f"camera stream {self.path}: unknown message kind {kind} (1 frame, 2 end, "
                                      f"3 heartbeat): a newer camera process than this daemon?")
                if channels not in (1, 3) or not (1 <= h <= MAX_SIDE and 1 <= w <= MAX_SIDE):
                    raise CameraError(f"camera stream {self.path}: frame {index} is {h}x{w}x{channels}: want 1 to "
                                      f"{MAX_SIDE} px a side and 1 or 3 channels")
                if last_index is not None and index <= last_index:
                    raise CameraError(f"camera stream {self.path}: frame index {index} after {last_index}: a "
                                      f"camera counts its triggers upwards; restart the camera process")
                if last_index is not None:
                    self.dropped += index - last_index - 1
                last_index = index
                image = np.empty((h, w) if channels == 1 else (h, w, 3), np.uint8)
                if not self._read_exact(memoryview(image).cast("B"), stop):
                    return
                self.received += 1
                yield Frame(image, t_us, index, encoder if flags & 1 else None)
        finally:
            self.sock.close()
            self.sock = None

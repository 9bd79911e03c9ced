"""The serial line to the MCU: opens the port, writes whole frames (paced if asked), reads and decodes, reconnects."""

from __future__ import annotations

import logging
import threading
import time
from typing import Protocol

import serial

from stripeline.proto import uart as P

from ..priority import set_thread_nice
from .errors import NoBoardError

log = logging.getLogger(__name__)


class SerialPort(Protocol):
    """The part of a pyserial port the link uses."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


class PortOpener(Protocol):
    """Opens the port at `url`; raises serial.SerialException, OSError or ValueError when it cannot."""

    def __call__(self, url: str, baudrate: int) -> SerialPort: ...


def open_serial(url: str, baudrate: int) -> SerialPort:
    """pyserial's port for `url` (a device, the emulated MCU's pty, rfc2217://...) in the MCU's 8N2 framing."""
    return serial.serial_for_url(url, baudrate=baudrate, stopbits=serial.STOPBITS_TWO, timeout=0.02,
                                 write_timeout=1.0)


class Receiver(Protocol):
    """What the reader thread hands on, in arrival order."""

    def message(self, msg: P.Message) -> None: ...

    def damaged(self) -> None:
        """Bytes arrived that were no valid frame (line noise, or a frame cut short)."""

    def reconnected(self) -> None:
        """The port came back after it dropped: the MCU may have missed anything in between."""

    def idle(self) -> None:
        """Between reads (at least every read timeout, 20 ms): the receiver's own periodic work."""

    def ended(self, why: str) -> None:
        """The reader stops for good: the port dropped and reconnecting is off."""


class Transport:
    """One serial port, written from any thread (whole frames only, so that retries and heartbeats never
    interleave on the wire) and read by `run` on the reader thread."""

    # A UART's bytes come one at a time (an emulator's, or a port without a latency timer): in the middle of a frame
    # the reader waits the time this many more bytes take before it reads again, so a frame is read in one or two
    # reads, not byte by byte (each read wakes the thread and takes the interpreter from the part's cut: issue 16)
    FRAME_REST_BYTES = 16

    def __init__(self, url: str, *, baudrate: int, open_port: PortOpener = open_serial, byte_gap_s: float = 0.0,
                 reconnect: bool = True, reader_nice: int = 0) -> None:
        self.url = url
        self.reader_nice = int(reader_nice)    # the reader thread's nice value (priority.set_thread_nice)
        self.decoder = P.FrameDecoder()
        self.last_write = 0.0                  # monotonic s of the last frame sent (the heartbeat skips after one)
        self.reconnects = 0
        self._baudrate = baudrate
        self._open_port = open_port
        self._byte_gap_s = byte_gap_s          # pacing for real UARTs (SBUF holds one byte)
        self._reconnect = reconnect
        self._port: SerialPort | None = None
        self._write_lock = threading.Lock()

    @property
    def line_errors(self) -> int:
        """Frames lost on the way from the MCU (bad CRC or framing), as the decoder counted them."""
        return self.decoder.crc_errors + self.decoder.framing_errors

    def open(self) -> None:
        try:
            self._port = self._open_port(self.url, self._baudrate)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise NoBoardError(
                f"cannot open {self.url!r}: {exc}. Check that the board is plugged in, the port name, "
                f"and that you may use it (group dialout); for the emulator, that it is running.") from exc

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (OSError, serial.SerialException):
                pass

    def write(self, frame: bytes) -> None:
        """Send one frame; a failed write is logged and left to the command's retries (or the next heartbeat)."""
        with self._write_lock:
            port = self._port
            if port is None:
                return
            self.last_write = time.monotonic()
            try:
                if self._byte_gap_s:
                    for b in frame:
                        port.write(bytes([b]))
                        port.flush()
                        time.sleep(self._byte_gap_s)
                else:
                    port.write(frame)
            except (serial.SerialException, OSError) as exc:
                log.warning("write to %s failed: %s", self.url, exc)

    def run(self, stop: threading.Event, receiver: Receiver) -> None:
        """The reader thread: bytes -> frames -> messages for `receiver`, until `stop` (which a drop sets when
        reconnecting is off, after telling `receiver`)."""
        why = set_thread_nice(self.reader_nice)
        if why is not None:
            log.warning("%s: the reader's nice value %d not applied (%s)", self.url, self.reader_nice, why)
        while not stop.is_set():
            port = self._port
            try:
                if port is None:
                    raise serial.SerialException("port closed")
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError) as exc:
                if stop.is_set():
                    return
                if not self._reconnect:
                    log.error("%s dropped (%s); reconnecting is off: the link stops", self.url, exc)
                    receiver.ended(f"{self.url} dropped ({exc})")
                    stop.set()
                    return
                log.warning("%s dropped (%s); reconnecting", self.url, exc)
                if self._reopen(stop):
                    receiver.reconnected()
                continue
            receiver.idle()
            if data:
                bad = self.line_errors
                for frame in self.decoder.feed(data):
                    try:
                        msg = P.decode_message(frame)
                    except ValueError as exc:
                        log.debug("ignored frame: %s", exc)
                        continue
                    receiver.message(msg)
                if self.line_errors != bad:
                    receiver.damaged()
                if self.decoder.in_frame:
                    stop.wait(self.FRAME_REST_BYTES * 10.0 / self._baudrate)

    def _reopen(self, stop: threading.Event) -> bool:
        """Close the dropped port and open it again every 0.2 s until it opens (True) or `stop` (False)."""
        self.close()
        while not stop.is_set():
            time.sleep(0.2)
            try:
                self.open()
            except NoBoardError:
                continue
            self.reconnects += 1
            return True
        return False

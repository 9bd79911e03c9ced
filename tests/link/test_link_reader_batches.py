"""The MCU link's reader reads a frame whose bytes trickle in at the UART's pace in one or two reads, not byte by byte."""

import threading
import time

from stripeline.edge.link.transport import Transport
from stripeline.proto import uart as P

BAUD = 172800


class TricklingPort:
    """A SerialPort whose bytes become readable one at a time, each a byte time (10 bits) after the last."""

    def __init__(self, data: bytes, baudrate: int) -> None:
        self.data, self.byte_s = data, 10.0 / baudrate
        self.t0 = time.monotonic()
        self.taken = 0
        self.reads = 0

    def _ready(self) -> int:
        return min(len(self.data), int((time.monotonic() - self.t0) / self.byte_s)) - self.taken

    @property
    def in_waiting(self) -> int:
        return max(self._ready(), 0)

    def read(self, size: int = 1) -> bytes:
        end = time.monotonic() + 0.02                    # a real port's read timeout
        while self._ready() <= 0 and time.monotonic() < end:
            time.sleep(self.byte_s / 4)                  # (a port's read returns once a byte is there)
        n = min(max(self._ready(), 0), size)
        out = self.data[self.taken:self.taken + n]
        self.taken += n
        if n:
            self.reads += 1
        return out

    def write(self, data) -> int:
        return len(data)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class Collect:
    def __init__(self) -> None:
        self.messages = []

    def message(self, msg) -> None:
        self.messages.append(msg)

    def damaged(self) -> None:
        raise AssertionError("no byte was damaged")

    def reconnected(self) -> None:
        pass

    def idle(self) -> None:
        pass

    def ended(self, why: str) -> None:
        pass


def test_a_trickling_frame_is_read_whole_not_byte_by_byte():
    frames = [P.encode_frame(P.MSG_EVENT, seq, bytes([1, seq, 0, 0, 0, seq, 0])) for seq in range(1, 21)]
    wire = b"".join(frames)
    port = TricklingPort(wire, BAUD)
    transport = Transport("fake://trickle", baudrate=BAUD, open_port=lambda url, baudrate: port)
    transport.open()
    got, stop = Collect(), threading.Event()
    reader = threading.Thread(target=transport.run, args=(stop, got), daemon=True)
    reader.start()
    deadline = time.monotonic() + 5.0
    while len(got.messages) < len(frames) and time.monotonic() < deadline:
        time.sleep(0.005)
    stop.set()
    reader.join(2)
    assert [m.seq for m in got.messages] == list(range(1, 21))     # every frame, in order, none damaged
    # byte by byte would be one read a byte (>= 10 a frame here); waiting for a frame's rest: about two a frame
    assert port.reads <= 3 * len(frames), f"{port.reads} reads for {len(frames)} frames of {len(wire)} bytes"

"""Frames on the UART: SLIP stuffing, CRC-16/CCITT-FALSE, the frame encoder and the resynchronising decoder."""

from __future__ import annotations

from dataclasses import dataclass

from .constants import SLIP_END, SLIP_ESC, SLIP_ESC_END, SLIP_ESC_ESC


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor (check 0x29B1)."""
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def slip_stuff(body: bytes) -> bytes:
    return body.replace(bytes([SLIP_ESC]), bytes([SLIP_ESC, SLIP_ESC_ESC])).replace(
        bytes([SLIP_END]), bytes([SLIP_ESC, SLIP_ESC_END]))


def encode_frame(mtype: int, seq: int, payload: bytes = b"") -> bytes:
    """One wire frame: END, stuffed (type, seq, payload, CRC big-endian), END."""
    body = bytes([mtype & 0xFF, seq & 0xFF]) + bytes(payload)
    body += crc16(body).to_bytes(2, "big")
    return bytes([SLIP_END]) + slip_stuff(body) + bytes([SLIP_END])


@dataclass
class Frame:
    type: int
    seq: int
    payload: bytes


class FrameDecoder:
    """Byte-stream to frames. Bad escapes, bad CRC or runt frames are dropped and counted;
    decoding resynchronises at the next END, so nothing after the damage is lost."""

    def __init__(self, max_len: int = 256):
        self.max_len = max_len
        self._buf = bytearray()
        self._esc = False
        self._bad = False
        self.crc_errors = 0
        self.framing_errors = 0

    @property
    def in_frame(self) -> bool:
        """Bytes of a frame have come and its END has not (the reader may wait for the rest)."""
        return bool(self._buf) or self._esc

    def feed(self, data: bytes) -> list[Frame]:
        out = []
        for c in data:
            if c == SLIP_END:
                if self._bad:
                    self.framing_errors += 1
                elif self._buf:
                    frame = self._finish(bytes(self._buf))
                    if frame is not None:
                        out.append(frame)
                self._buf.clear()
                self._esc = self._bad = False
                continue
            if self._esc:
                self._esc = False
                if c == SLIP_ESC_END:
                    c = SLIP_END
                elif c == SLIP_ESC_ESC:
                    c = SLIP_ESC
                else:
                    self._bad = True
            elif c == SLIP_ESC:
                self._esc = True
                continue
            if len(self._buf) >= self.max_len:
                self._bad = True
            else:
                self._buf.append(c)
        return out

    def _finish(self, body: bytes):
        if len(body) < 4 or crc16(body) != 0:
            self.crc_errors += 1
            return None
        return Frame(body[0], body[1], body[2:-2])

"""The conveyor UART protocol on the edge side: SLIP framing, CRC-16/CCITT-FALSE and the message layouts."""

from __future__ import annotations

import struct
from dataclasses import dataclass

# Mirrors proto/stripeline_proto.h (tests/mcu/test_mcu_proto.py checks every value).
PROTO_VERSION = 1
SLIP_END, SLIP_ESC, SLIP_ESC_END, SLIP_ESC_ESC = 0xC0, 0xDB, 0xDC, 0xDD
MAX_CMD_FRAME = 8

CMD_HELLO = 0x01
CMD_STATUS = 0x02
CMD_MOTOR = 0x03
CMD_SET_TRIGGER = 0x04
CMD_SCHEDULE_REJECT = 0x05
CMD_CLEAR_FAULTS = 0x06
CMD_HEARTBEAT = 0x07
CMD_REPLAY = 0x08
CMD_GET_TRIGGER = 0x09

MSG_ACK = 0x80
MSG_NAK = 0x81
MSG_HELLO_R = 0x82
MSG_STATUS = 0x83
MSG_EVENT = 0x90
MSG_TRIGGER = 0x91

EVK_GATE = 0x10
EVK_FAULT = 0x20
EVK_BOOT = 0x30
EVK_GATE_B = 0x01
EVK_BLOCKED = 0x02

FAULT_HEARTBEAT = 1
FAULT_JAM = 2
FAULT_NAMES = {FAULT_HEARTBEAT: "heartbeat lost", FAULT_JAM: "jam"}

E_BAD_LEN = 1
E_UNKNOWN_CMD = 2
E_BAD_ARG = 3
E_FAULT_LATCHED = 4
E_QUEUE_FULL = 5
E_LATE = 6
E_GONE = 7
E_RANGE = 8
ERROR_NAMES = {
    E_BAD_LEN: "bad payload length",
    E_UNKNOWN_CMD: "unknown command",
    E_BAD_ARG: "bad argument",
    E_FAULT_LATCHED: "a fault is latched (clear faults first)",
    E_QUEUE_FULL: "reject queue full",
    E_LATE: "encoder count already passed",
    E_GONE: "no longer stored on the MCU",
    E_RANGE: "too far ahead",
}

UART_BAUD = 172800
TICK_HZ = 1800
DEBOUNCE_TICKS = 4
SPEED_WINDOW_MS = 256
TELEMETRY_MS = 128
HB_TIMEOUT_MS = 400
EVENT_SLOTS = 4
EVENT_COPIES = 3
REJECT_SLOTS = 4
REJECT_MAX_AHEAD = 32767
TRIGGER_MAX = 32767

COMMAND_NAMES = {
    CMD_HELLO: "hello", CMD_STATUS: "status", CMD_MOTOR: "motor", CMD_SET_TRIGGER: "set-trigger",
    CMD_SCHEDULE_REJECT: "schedule-reject", CMD_CLEAR_FAULTS: "clear-faults",
    CMD_HEARTBEAT: "heartbeat", CMD_REPLAY: "replay", CMD_GET_TRIGGER: "get-trigger",
}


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


# ---- decoded messages -------------------------------------------------------------

@dataclass(frozen=True)
class Ack:
    seq: int
    command: int


@dataclass(frozen=True)
class Nak:
    seq: int
    command: int
    error: int

    @property
    def reason(self) -> str:
        return ERROR_NAMES.get(self.error, f"error {self.error}")


@dataclass(frozen=True)
class Hello:
    seq: int
    fw_version: tuple
    proto_version: int
    clock_khz: int
    tick_hz: int
    debounce_ticks: int
    hb_timeout_ms: int
    speed_window_ms: int
    event_slots: int
    reject_slots: int
    last_seq: int
    banner: str


@dataclass(frozen=True)
class Status:
    seq: int
    uptime_ms: int
    count: int
    window_counts: int
    motor_on: bool
    gate_a_clear: bool
    gate_b_clear: bool
    duty_target: int
    duty_now: int
    faults: int
    trigger_n: int
    trigger_k: int
    rejects_pending: int
    rejects_fired: int
    event_head: int
    crc_errors: int
    framing_errors: int
    overruns: int
    dropped_events: int

    @property
    def speed_cps(self) -> float:
        """Encoder counts per second over the firmware's fixed window."""
        return self.window_counts * 1000.0 / SPEED_WINDOW_MS


@dataclass(frozen=True)
class Event:
    seq: int
    kind: int
    count: int
    ms16: int

    @property
    def is_gate(self) -> bool:
        return self.kind & 0xF0 == EVK_GATE

    @property
    def gate(self) -> str:
        return "B" if self.kind & EVK_GATE_B else "A"

    @property
    def blocked(self) -> bool:
        return bool(self.kind & EVK_BLOCKED)

    @property
    def is_fault(self) -> bool:
        return self.kind & 0xF0 == EVK_FAULT

    @property
    def fault_code(self) -> int:
        return self.kind & 0x0F

    @property
    def is_boot(self) -> bool:
        return self.kind & 0xF0 == EVK_BOOT


@dataclass(frozen=True)
class Trigger:
    seq: int
    k: int
    count: int


_STATUS = struct.Struct("<IIHBBBBHHBBBBBBB")


def decode_message(frame: Frame):
    """Frame -> Ack/Nak/Hello/Status/Event/Trigger; ValueError for a malformed one."""
    t, s, p = frame.type, frame.seq, frame.payload
    try:
        if t == MSG_ACK and len(p) == 1:
            return Ack(s, p[0])
        if t == MSG_NAK and len(p) == 2:
            return Nak(s, p[0], p[1])
        if t == MSG_HELLO_R and len(p) >= 15:
            major, minor, proto, khz, tick, deb, hb, win, evs, rjs, last = struct.unpack_from("<BBBHHBHHBBB", p)
            return Hello(s, (major, minor), proto, khz, tick, deb, hb, win, evs, rjs, last,
                         p[15:].decode("ascii", "replace"))
        if t == MSG_STATUS and len(p) == _STATUS.size:
            (ms, count, win, flags, dt, dn, faults, tn, tk, rn, rf, evh, ce, fe, ov, dr) = _STATUS.unpack(p)
            return Status(s, ms, count, win, bool(flags & 0x02), bool(flags & 0x04), bool(flags & 0x08),
                          dt, dn, faults, tn, tk, rn, rf, evh, ce, fe, ov, dr)
        if t == MSG_EVENT and len(p) == 7:
            kind, count, ms = struct.unpack("<BIH", p)
            return Event(s, kind, count, ms)
        if t == MSG_TRIGGER and len(p) == 6:
            k, count = struct.unpack("<HI", p)
            return Trigger(s, k, count)
    except (struct.error, UnicodeDecodeError) as exc:
        raise ValueError(f"malformed message type 0x{t:02x}: {exc}") from exc
    raise ValueError(f"unknown or malformed message type 0x{t:02x} with {len(p)} payload bytes")


def encode_command(cmd: int, seq: int, *args) -> bytes:
    """Wire frame of a command, arguments as the message table gives them."""
    if cmd == CMD_MOTOR:
        on, duty = args
        payload = bytes([1 if on else 0, int(duty) & 0xFF])
    elif cmd in (CMD_SET_TRIGGER, CMD_GET_TRIGGER):
        payload = struct.pack("<H", int(args[0]))
    elif cmd == CMD_SCHEDULE_REJECT:
        payload = struct.pack("<I", int(args[0]) & 0xFFFFFFFF)
    elif cmd == CMD_REPLAY:
        payload = bytes([int(args[0]) & 0xFF])
    else:
        payload = b""
    return encode_frame(cmd, seq, payload)

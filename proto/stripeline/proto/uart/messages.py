"""The messages inside frames: the MCU's replies and events decoded, the edge's commands encoded."""

from __future__ import annotations

import struct
from dataclasses import dataclass

from .constants import (CAPTURE_MISSED, CMD_GET_TRIGGER, CMD_MOTOR, CMD_REPLAY, CMD_SCHEDULE_REJECT, CMD_SET_CAPTURE,
                        CMD_SET_TRIGGER, ERROR_NAMES, EVK_BLOCKED, EVK_BOOT, EVK_CAPTURE, EVK_FAULT, EVK_GATE, EVK_GATE_B, MSG_ACK, MSG_EVENT, MSG_HELLO_R,
                        MSG_NAK, MSG_STATUS, MSG_TRIGGER, SPEED_WINDOW_MS)
from .framing import Frame, encode_frame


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
    rejects_pending: int       # the schedule table's entries: rejects and colour captures pending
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

    @property
    def is_capture(self) -> bool:
        """The colour head's trigger fired (count: the count it fired at) or was missed (see capture_missed)."""
        return self.kind & 0xF0 == EVK_CAPTURE

    @property
    def capture_missed(self) -> str | None:
        """For a capture event: None if it fired, else why it was missed ("queue full", "late", or
        "reason N" for a code this codec does not know); count is then the count it was due at."""
        detail = self.kind & 0x0F
        return CAPTURE_MISSED.get(detail, f"reason {detail}") if detail else None


@dataclass(frozen=True)
class Trigger:
    seq: int
    k: int
    count: int


Message = Ack | Nak | Hello | Status | Event | Trigger

_STATUS = struct.Struct("<IIHBBBBHHBBBBBBB")


def decode_message(frame: Frame) -> Message:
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
    elif cmd in (CMD_SET_TRIGGER, CMD_GET_TRIGGER, CMD_SET_CAPTURE):
        payload = struct.pack("<H", int(args[0]))
    elif cmd == CMD_SCHEDULE_REJECT:
        payload = struct.pack("<I", int(args[0]) & 0xFFFFFFFF)
    elif cmd == CMD_REPLAY:
        payload = bytes([int(args[0]) & 0xFF])
    else:
        payload = b""
    return encode_frame(cmd, seq, payload)

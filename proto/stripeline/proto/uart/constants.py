"""The protocol's numbers: command and message types, error codes, build figures (one copy of stripeline_proto.h)."""

# Mirrors proto/stripeline_proto.h (tests/mcu/test_mcu_proto.py checks every value).
PROTO_VERSION = 1
FW_VERSION_MAJOR, FW_VERSION_MINOR = 1, 1     # the firmware this codec was written with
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
CMD_SET_CAPTURE = 0x0A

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
EVK_CAPTURE = 0x40
EVK_CAPTURE_FULL = 0x01
EVK_CAPTURE_LATE = 0x02
# why a colour capture was missed (EVENT kind EVK_CAPTURE | reason)
CAPTURE_MISSED = {EVK_CAPTURE_FULL: "queue full", EVK_CAPTURE_LATE: "late"}

FAULT_HEARTBEAT = 1
FAULT_JAM = 2
FAULT_NAMES = {FAULT_HEARTBEAT: "heartbeat lost", FAULT_JAM: "jam"}


def fault_names(latched: int) -> list[str]:
    """STATUS.faults (latched bit 1 << (code - 1) per fault code) -> the faults' names, lowest code first;
    a bit no code names is shown as "unknown fault code N" (a newer firmware), never dropped."""
    if isinstance(latched, bool) or not isinstance(latched, int) or not 0 <= latched <= 0xFF:
        raise ValueError(f"latched faults must be the STATUS byte 0..255, got {latched!r:.40}")
    return [FAULT_NAMES.get(code, f"unknown fault code {code}") for code in range(1, 9) if latched >> (code - 1) & 1]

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
    E_QUEUE_FULL: "schedule queue full (rejects and colour captures)",
    E_LATE: "encoder count already passed",
    E_GONE: "no longer stored on the MCU",
    E_RANGE: "too far ahead (or out of range)",
}

UART_BAUD = 172800
TICK_HZ = 1800
DEBOUNCE_TICKS = 4
SPEED_WINDOW_MS = 256
TELEMETRY_MS = 128
HB_TIMEOUT_MS = 400
EVENT_SLOTS = 4
EVENT_COPIES = 3
REJECT_SLOTS = 4            # the schedule table's slots, shared by rejects and colour captures
REJECT_MAX_AHEAD = 32767
TRIGGER_MAX = 32767
CAPTURE_MAX = 32767
REJECT_PULSE_MS = 20
CAPTURE_PULSE_TICKS = 5     # 2.78 ms at TICK_HZ

COMMAND_NAMES = {
    CMD_HELLO: "hello", CMD_STATUS: "status", CMD_MOTOR: "motor", CMD_SET_TRIGGER: "set-trigger",
    CMD_SCHEDULE_REJECT: "schedule-reject", CMD_CLEAR_FAULTS: "clear-faults",
    CMD_HEARTBEAT: "heartbeat", CMD_REPLAY: "replay", CMD_GET_TRIGGER: "get-trigger", CMD_SET_CAPTURE: "set-capture",
}

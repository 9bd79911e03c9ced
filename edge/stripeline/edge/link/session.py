"""What the edge made of the MCU: the handshake, the settings it gave, and giving them again after a reset."""

from __future__ import annotations

import logging
import threading

from stripeline.proto import uart as P
from .commands import CommandChannel
from .counts import CountClock
from .errors import CommandRefused, McuTimeout, WrongFirmwareError
from .sequencing import EventStream
from .transport import Transport

log = logging.getLogger(__name__)

BANNER = "stripeline-c51"


class Session:
    """Brings the link up (firmware and protocol checked, seq numbering resumed, the event stream started), sets
    the trigger interval, colour-head distance, motor and rejects while keeping what it set, and re-applies that after the MCU reset
    or the port reconnected. `up` is set once the firmware answered hello: heartbeats and checks wait for it."""

    def __init__(self, commands: CommandChannel, transport: Transport, clock: CountClock,
                 stream: EventStream) -> None:
        self.hello_info: P.Hello | None = None
        self.start_status: P.Status | None = None       # the MCU as this session found it
        self.start_history: list = []                   # its events from before (see _history)
        self.up = threading.Event()
        self._commands = commands
        self._transport = transport
        self._clock = clock
        self._stream = stream
        self._lock = threading.Lock()
        self._trigger = 0
        self._capture = 0                      # gate A to colour head, counts (0: off)
        self._motor: int | None = None         # duty while on
        # edge counts scheduled and not yet passed: few, the MCU accepts REJECT_SLOTS at a time
        self._rejects: list[int] = []

    def handshake(self) -> None:
        url = self._transport.url
        try:
            hello = self._commands.hello()
        except McuTimeout as exc:
            garbage = self._transport.line_errors
            if garbage:
                raise WrongFirmwareError(
                    f"{url}: bytes arrive but no valid stripeline frame ({garbage} bad frames): wrong "
                    f"firmware or baud rate (the MCU talks {P.UART_BAUD} baud 8N2); flash mcu/build/conveyor.ihx"
                ) from exc
            raise
        self._check_firmware(hello)
        self.hello_info = hello
        self.up.set()
        self._commands.resume(hello.last_seq)
        st = self._commands.status()
        self.start_status = st
        self._clock.start(st)
        self._stream.start(st.event_head)
        self.start_history = self._history(st.event_head)

    def _check_firmware(self, hello: P.Hello) -> None:
        if hello.banner != BANNER or hello.proto_version != P.PROTO_VERSION:
            raise WrongFirmwareError(
                f"{self._transport.url}: firmware {hello.banner!r} speaks protocol {hello.proto_version}, this "
                f"edge speaks {BANNER!r} protocol {P.PROTO_VERSION}: flash mcu/build/conveyor.ihx from this checkout")

    def _history(self, head: int) -> list:
        """The events the MCU still holds from before this session (its last EVENT_SLOTS), oldest first: what a
        restarted edge can learn of the parts that entered while it was away. Not delivered as events (their
        parts' frames were not taken); the daemon's side reports them."""
        seqs = [(head - i) % 256 for i in range(P.EVENT_SLOTS, 0, -1)]
        self._stream.want_history(seqs)
        for s in seqs:
            try:
                self._commands.command(P.CMD_REPLAY, s, retries=3)
            except CommandRefused:
                pass                           # E_GONE: not stored (before the MCU's boot, or overwritten)
            except McuTimeout:
                log.warning("event %d of the MCU's history did not come", s)
        return self._stream.take_history()

    # ---- settings ----

    def set_trigger(self, n: int) -> None:
        if not 0 <= int(n) <= P.TRIGGER_MAX:
            raise ValueError(f"trigger interval must be 0..{P.TRIGGER_MAX} counts, not {n}")
        self._stream.restart_triggers()
        self._commands.command(P.CMD_SET_TRIGGER, int(n))
        self._stream.triggers_restarted()
        with self._lock:
            self._trigger = int(n)

    @property
    def capture_distance(self) -> int:
        with self._lock:
            return self._capture

    def set_capture_distance(self, counts: int) -> None:
        if isinstance(counts, bool) or not isinstance(counts, int) or not 0 <= counts <= P.CAPTURE_MAX:
            raise ValueError(f"the gate-to-colour-head distance must be a whole number of encoder counts 0..{P.CAPTURE_MAX} "
                             f"(0 = colour head off), not {counts!r:.40}")
        self._commands.command(P.CMD_SET_CAPTURE, counts)
        with self._lock:
            self._capture = counts
        # (parts that cleared gate A before this took the old distance: the MCU scheduled them already)
        self._stream.capture_distance = counts

    def motor(self, on: bool, duty: int) -> None:
        if not 0 <= int(duty) <= 255:
            raise ValueError(f"duty must be 0..255, not {duty}")
        self._commands.command(P.CMD_MOTOR, bool(on), int(duty))
        with self._lock:
            self._motor = int(duty) if on else None

    def schedule_reject(self, count: int) -> None:
        self._commands.command(P.CMD_SCHEDULE_REJECT, self._clock.mcu_count(int(count)))
        with self._lock:
            self._rejects.append(int(count))

    def passed(self, edge_count: int) -> None:
        """The belt is at `edge_count`: the rejects before it have fired."""
        with self._lock:
            self._rejects = [c for c in self._rejects if c > edge_count]

    # ---- after a reset or reconnect (the service thread) ----

    def restore(self) -> None:
        """Hello again (the firmware checked again: after a reconnect another board may be on the port; numbering
        on from the MCU's last seq), then trigger, colour-head distance, pending rejects and motor re-applied."""
        hello = self._commands.hello()
        self._check_firmware(hello)
        self.hello_info = hello
        if self.hello_info.last_seq:                # (0 after a reset: any seq is new to it)
            self._commands.resume(self.hello_info.last_seq)
        st = self._commands.status()
        # each setting read when it is sent: one the caller changes meanwhile is sent as changed
        with self._lock:
            n = self._trigger
        if n:
            self._stream.restart_triggers()
            self._commands.command(P.CMD_SET_TRIGGER, n)
            self._stream.triggers_restarted()
        with self._lock:
            d = self._capture
        if d:
            self._commands.command(P.CMD_SET_CAPTURE, d)
        with self._lock:
            rejects = list(self._rejects)
        for c in rejects:
            try:
                self._commands.command(P.CMD_SCHEDULE_REJECT, self._clock.mcu_count(c))
            except CommandRefused as exc:
                log.warning("reject at %d not restored: %s", c, exc)
        with self._lock:
            duty = self._motor
        if duty is not None and not st.faults:
            self._commands.command(P.CMD_MOTOR, True, duty)

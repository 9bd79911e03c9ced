"""McuLink: the edge's driver for the conveyor MCU, composed of its transport, commands, streams and heartbeat."""

from __future__ import annotations

import threading
import time

from stripeline.proto import uart as P
from .commands import CommandChannel
from .counts import CountClock
from .errors import McuError
from .events import EventQueue, EventSink, guarded
from .heartbeat import Heartbeat
from .jobs import RepairQueue
from .receive import SILENT_S, Router
from .repairs import RepairService
from .sequencing import EventStream
from .session import Session
from .transport import PortOpener, Transport, open_serial


class McuLink:
    """Link to the conveyor MCU over `open_port(url, baudrate)` (pyserial's serial_for_url: a port, or the
    emulated MCU's pty).

    Commands block until ACKed (retried with the same seq, which the MCU executes once) and
    are safe from any thread. Events (GateEdge, TriggerPulse, CaptureEvent, CaptureMissed, FaultEvent,
    McuReset, LostEvent) go to `on_event` if given, else to `events` (a bounded queue.Queue): events in order,
    trigger pulses as their reports come (a damaged one's when its repair answers, after newer ones);
    gaps are detected by sequence number and asked for again (at most as far back as the MCU
    can answer). A heartbeat is sent every `heartbeat_s` while `auto_heartbeat` is set: without
    it the MCU stops the motor. Nothing from the MCU for `silent_s` raises LinkFault("silent")
    (cleared by its next frame). Encoder counts are 64-bit and continuous across the u32 wrap
    and MCU resets (`edge_count`). Events are delivered from the reader thread only.
    """

    def __init__(self, url: str, *, baudrate: int = P.UART_BAUD, timeout: float = 0.25, retries: int = 8,
                 heartbeat_s: float = 0.05, auto_heartbeat: bool = True, on_event: EventSink | None = None,
                 reconnect: bool = True, byte_gap_s: float = 0.0, open_port: PortOpener = open_serial,
                 silent_s: float = SILENT_S, reader_nice: int = 0):
        self.url = url
        self.events = EventQueue()
        self._on_event = on_event
        sink = self.events if on_event is None else guarded(on_event)
        self._transport = Transport(url, baudrate=baudrate, open_port=open_port, byte_gap_s=byte_gap_s,
                                    reconnect=reconnect, reader_nice=reader_nice)
        self._commands = CommandChannel(self._transport, url, timeout=timeout, retries=retries)
        self._clock = CountClock()
        self._jobs = RepairQueue()
        self._stream = EventStream(self._clock, self._jobs, sink)
        self._session = Session(self._commands, self._transport, self._clock, self._stream)
        self._router = Router(self._commands, self._clock, self._stream, self._session, self._jobs, sink,
                              silent_s=silent_s)
        self._service = RepairService(self._jobs, self._commands, self._stream, self._session)
        self._heartbeat = Heartbeat(self._transport, heartbeat_s, self._session.up, auto_heartbeat)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    # ---- life cycle ---------------------------------------------------------------
    def open(self) -> "McuLink":
        """Open the port, start the reader, service and heartbeat threads, check the firmware. On an error
        everything opened is closed again."""
        self._router.last_heard = time.monotonic()
        self._transport.open()
        self._stop.clear()
        for target, args, name in ((self._transport.run, (self._stop, self._router), "mcu-reader"),
                                   (self._service.run, (self._stop,), "mcu-service"),
                                   (self._heartbeat.run, (self._stop,), "mcu-heartbeat")):
            t = threading.Thread(target=target, args=args, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        try:
            self._session.handshake()
        except McuError:
            self.close()
            raise
        return self

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        self._threads.clear()
        self._transport.close()

    def __enter__(self) -> "McuLink":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- commands -----------------------------------------------------------------
    def command(self, cmd: int, *args, retries: int | None = None):
        """Send one command, wait for its ACK; returns (Ack, data reply or None). Raises on NAK/timeout."""
        return self._commands.command(cmd, *args, retries=retries)

    def hello(self) -> P.Hello:
        return self._commands.hello()

    def status(self) -> P.Status:
        """A fresh status frame (the reader has already taken note of it)."""
        return self._commands.status()

    def motor(self, on: bool, duty: int = 255) -> None:
        self._session.motor(on, duty)

    def set_trigger(self, n: int) -> None:
        """Trigger the camera every n encoder counts (0 = off); the next pulse is n counts from now."""
        self._session.set_trigger(n)

    def set_capture_distance(self, counts: int) -> None:
        """Fire the colour head for every part when its centre is `counts` encoder counts past the entry gate (the
        midpoint of gate A's blocked and cleared counts + counts; 0 = off, at most P.CAPTURE_MAX). Kept and set
        again after an MCU reset. Each part then brings a CaptureEvent (or a CaptureMissed saying why not)."""
        self._session.set_capture_distance(counts)

    @property
    def capture_distance(self) -> int:
        """The gate-to-colour-head distance set (counts; 0 = off)."""
        return self._session.capture_distance

    def schedule_reject(self, count: int) -> None:
        """Pulse the reject output at encoder count `count` (edge counts, continuous across resets)."""
        self._session.schedule_reject(count)

    def clear_faults(self) -> None:
        self._commands.command(P.CMD_CLEAR_FAULTS)

    def heartbeat(self) -> None:
        """Send one heartbeat frame without waiting (see Heartbeat.beat)."""
        self._heartbeat.beat()

    # ---- state --------------------------------------------------------------------
    @property
    def auto_heartbeat(self) -> bool:
        return self._heartbeat.enabled

    @auto_heartbeat.setter
    def auto_heartbeat(self, on: bool) -> None:
        # (the daemon takes the heartbeat over once it runs; tests fall silent on purpose)
        self._heartbeat.enabled = bool(on)

    @property
    def on_event(self) -> EventSink | None:
        return self._on_event

    @property
    def hello_info(self) -> P.Hello | None:
        return self._session.hello_info

    @property
    def last_status(self) -> P.Status | None:
        return self._router.last_status

    @property
    def faults(self) -> int:
        st = self.last_status
        return st.faults if st else 0

    @property
    def count_offset(self) -> int:
        return self._clock.offset

    def edge_count(self, mcu_count: int) -> int:
        """An MCU u32 count (e.g. a status's) as the link's continuous 64-bit count."""
        return self._clock.edge_count(mcu_count)

    @property
    def silent(self) -> bool:
        """Nothing valid came from the MCU for `silent_s` (see LinkFault "silent")."""
        return self._router.silent

    @property
    def quiet_s(self) -> float:
        """Seconds since the newest valid frame from the MCU."""
        return time.monotonic() - self._router.last_heard

    @property
    def start_status(self) -> P.Status | None:
        """The MCU's status as this link found it at open (uptime > 0 s and a count: it ran before)."""
        return self._session.start_status

    @property
    def start_history(self) -> list:
        """The MCU's events from before this link opened (its last EVENT_SLOTS), oldest first."""
        return list(self._session.start_history)

    @property
    def line_errors(self) -> int:
        """Frames from the MCU lost to the line (bad CRC or framing) since the link was made."""
        return self._transport.line_errors

    @property
    def stats(self) -> dict[str, int]:
        return {"retries": self._commands.retries_sent, "replays": self._service.replays,
                "lost": self._stream.lost, "resets": self._clock.resets,
                "reconnects": self._transport.reconnects, "naks": self._commands.naks,
                "stale_answers": self._commands.stale_answers, "refused": self._stream.refused,
                "duplicates": self._stream.duplicates, "repairs_queued": self._jobs.queued,
                "repairs_peak": self._jobs.peak, "silences": self._router.silences,
                "count_wraps": self._clock.count_wraps, "uptime_wraps": self._clock.uptime_wraps,
                "events_dropped": self.events.dropped, "captures": self._stream.captures,
                "captures_missed": self._stream.captures_missed}

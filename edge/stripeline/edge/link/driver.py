"""McuLink: the edge's driver for the conveyor MCU (commands with retry, ordered event stream, heartbeat, reconnect)."""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass

import serial

from stripeline.proto import uart as P
from .errors import CommandRefused, McuTimeout, NoBoardError, WrongFirmwareError

log = logging.getLogger(__name__)

BANNER = "stripeline-c51"


@dataclass(frozen=True)
class GateEdge:
    """A debounced IR gate edge: gate 'A' (entry) or 'B' (exit), encoder count and MCU time at the edge."""

    gate: str
    blocked: bool
    count: int
    ms: int
    seq: int


@dataclass(frozen=True)
class TriggerPulse:
    """A camera trigger pulse: `index` counts every pulse since the link opened; `count` is the encoder count."""

    index: int
    k: int
    count: int
    repaired: bool = False


@dataclass(frozen=True)
class FaultEvent:
    code: int
    name: str
    count: int
    ms: int


@dataclass(frozen=True)
class McuReset:
    """The MCU restarted (power glitch, watchdog, reflash); counts continue through `count_offset`."""

    count_offset: int
    uptime_before_ms: int


@dataclass(frozen=True)
class LostEvent:
    """An event the MCU no longer had when asked again (its ring had wrapped)."""

    kind: str
    seq: int


class _Resequencer:
    """Delivers a sequence-numbered stream in order, asking for gaps to be resent."""

    def __init__(self, modulo: int):
        self.mod = modulo
        self.expected = None
        self.held = {}
        self.missing_since = {}

    def reset(self, expected):
        self.expected = expected
        self.held.clear()
        self.missing_since.clear()

    def push(self, seq, item):
        """Returns (deliverable items in order, seqs now known missing)."""
        if self.expected is None:
            self.expected = seq
        ahead = (seq - self.expected) % self.mod
        if ahead >= self.mod // 2:
            return [], []                       # a duplicate of something delivered
        self.held[seq] = item
        self.missing_since.pop(seq, None)
        now = time.monotonic()
        missing = []
        for i in range(ahead):
            s = (self.expected + i) % self.mod
            if s not in self.held and s not in self.missing_since:
                self.missing_since[s] = now
                missing.append(s)
        return self._drain(), missing

    def give_up(self, seq):
        """Skip a seq that cannot be recovered; returns what becomes deliverable."""
        self.missing_since.pop(seq, None)
        self.held[seq] = None
        return self._drain()

    def _drain(self):
        out = []
        while self.expected in self.held:
            item = self.held.pop(self.expected)
            self.missing_since.pop(self.expected, None)
            if item is not None:
                out.append(item)
            self.expected = (self.expected + 1) % self.mod
        return out


class _Jobs:
    """The service thread's work, most urgent first: a restore, then event replays (the MCU keeps
    only EVENT_SLOTS events), then status checks, then triggers (recomputable for 255 pulses)."""

    RANK = {"restore": 0, "resync": 0, "event": 1, "check": 2, "trigger": 3}

    def __init__(self):
        self._q = queue.PriorityQueue()
        self._n = 0
        self._lock = threading.Lock()
        self._checks = 0

    def put(self, job):
        with self._lock:
            if job[0] == "check":
                if self._checks:
                    return                  # one pending check is enough
                self._checks += 1
            self._n += 1
            self._q.put((self.RANK[job[0]], self._n, job))

    def get(self, timeout):
        job = self._q.get(timeout=timeout)[2]
        if job[0] == "check":
            with self._lock:
                self._checks -= 1
        return job

    def empty(self):
        return self._q.empty()


class McuLink:
    """Link to the conveyor MCU over `serial.serial_for_url(url)` (a port, or the emulated MCU's pty).

    Commands block until ACKed (retried with the same seq, which the MCU executes once) and
    are safe from any thread. Events (GateEdge, TriggerPulse, FaultEvent, McuReset,
    LostEvent) arrive in order on `events` (a queue.Queue) and on `on_event` if given;
    gaps are detected by sequence number and asked for again. A heartbeat is sent every
    `heartbeat_s` while `auto_heartbeat` is set: without it the MCU stops the motor.
    Encoder counts are continuous across MCU resets (the link adds `count_offset`).
    """

    def __init__(self, url: str, *, baudrate: int = P.UART_BAUD, timeout: float = 0.25, retries: int = 8,
                 heartbeat_s: float = 0.05, auto_heartbeat: bool = True, on_event=None, reconnect: bool = True,
                 byte_gap_s: float = 0.0):
        self.url = url
        self.baudrate = baudrate
        self.timeout = timeout
        self.retries = retries
        self.heartbeat_s = heartbeat_s
        self.auto_heartbeat = auto_heartbeat
        self.on_event = on_event
        self.reconnect = reconnect
        self.byte_gap_s = byte_gap_s          # pacing for real UARTs (SBUF holds one byte)
        self.events: queue.Queue = queue.Queue()
        self.decoder = P.FrameDecoder()
        self.count_offset = 0
        self.hello_info = None
        self.last_status = None
        self.stats = {"retries": 0, "replays": 0, "lost": 0, "resets": 0, "reconnects": 0, "naks": 0}
        self._ser = None
        self._seq = 0
        self._cmd_lock = threading.Lock()
        self._write_lock = threading.Lock()       # whole frames only on the wire
        self._last_write = 0.0
        self._rtt = timeout / 4                   # smoothed command round trip, s
        self._cv = threading.Condition()
        self._answers = {}                    # seq -> Ack/Nak
        self._data = {}                       # seq -> Hello/Status reply
        self._stop = threading.Event()
        self._events = _Resequencer(256)
        self._triggers = _Resequencer(65536)
        self._trig_index = 0
        self._trig_last_k = 0
        self._repair = _Jobs()
        self._last_raw_count = 0
        self._last_uptime = None
        self._config = {"trigger": 0, "motor": None}
        self._rejects = []                    # edge counts scheduled and not yet passed
        self._threads = []

    # ---- life cycle ---------------------------------------------------------------
    def open(self):
        self._open_port()
        self._stop.clear()
        for target, name in ((self._reader, "mcu-reader"), (self._service, "mcu-service"),
                             (self._heartbeats, "mcu-heartbeat")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        self._handshake()
        return self

    def close(self):
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        self._threads.clear()
        if self._ser is not None:
            try:
                self._ser.close()
            except (OSError, serial.SerialException):
                pass
            self._ser = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    def _open_port(self):
        try:
            self._ser = serial.serial_for_url(self.url, baudrate=self.baudrate, stopbits=serial.STOPBITS_TWO,
                                              timeout=0.02, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise NoBoardError(
                f"cannot open {self.url!r}: {exc}. Check that the board is plugged in, the port name, "
                f"and that you may use it (group dialout); for the emulator, that it is running.") from exc

    def _handshake(self):
        try:
            hello = self.hello()
        except McuTimeout as exc:
            garbage = self.decoder.crc_errors + self.decoder.framing_errors
            if garbage:
                raise WrongFirmwareError(
                    f"{self.url}: bytes arrive but no valid stripeline frame ({garbage} bad frames): wrong "
                    f"firmware or baud rate (the MCU talks {P.UART_BAUD} baud 8N2); flash mcu/build/conveyor.ihx"
                ) from exc
            raise
        if hello.banner != BANNER or hello.proto_version != P.PROTO_VERSION:
            raise WrongFirmwareError(
                f"{self.url}: firmware {hello.banner!r} speaks protocol {hello.proto_version}, this edge speaks "
                f"{BANNER!r} protocol {P.PROTO_VERSION}: flash mcu/build/conveyor.ihx from this checkout")
        self.hello_info = hello
        with self._cmd_lock:
            self._seq = hello.last_seq        # number on from the MCU's last state-changing command
        st = self.status()
        self._last_uptime = st.uptime_ms
        self._events.reset(st.event_head)      # start with what happens from now on
        self._triggers.reset(None)

    # ---- commands -----------------------------------------------------------------
    def _next_seq(self):
        self._seq = self._seq % 255 + 1        # 1..255: 0 means "none" to the MCU
        return self._seq

    # queries whose data frame must arrive with the ACK (a lost one is asked again, same seq:
    # the MCU answers a repeated query again)
    _WANT_DATA = {P.CMD_HELLO, P.CMD_STATUS}

    def command(self, cmd: int, *args, retries: int | None = None):
        """Send one command, wait for its ACK; returns (Ack, data reply or None). Raises on NAK/timeout."""
        retries = self.retries if retries is None else retries
        with self._cmd_lock:
            seq = self._next_seq()
            frame = P.encode_command(cmd, seq, *args)
            for attempt in range(retries):
                if attempt:
                    self.stats["retries"] += 1
                with self._write_lock:
                    self._write(frame)
                sent = time.monotonic()
                # wait a few round trips (as measured), never longer than `timeout`
                deadline = sent + min(self.timeout, max(0.05, 4.0 * self._rtt))
                with self._cv:
                    while seq not in self._answers and time.monotonic() < deadline:
                        self._cv.wait(timeout=max(0.0, deadline - time.monotonic()))
                    ans = self._answers.pop(seq, None)
                    data = self._data.pop(seq, None)
                if ans is None or (cmd in self._WANT_DATA and data is None and isinstance(ans, P.Ack)):
                    self._rtt = min(self.timeout, self._rtt * 1.5)
                    continue
                self._rtt = 0.8 * self._rtt + 0.2 * (time.monotonic() - sent)
                if isinstance(ans, P.Nak):
                    self.stats["naks"] += 1
                    raise CommandRefused(f"MCU refused {P.COMMAND_NAMES.get(cmd, cmd)}: {ans.reason}", ans)
                return ans, data
            raise McuTimeout(
                f"no answer from the MCU at {self.url} to {P.COMMAND_NAMES.get(cmd, cmd)} after {retries} "
                f"tries: check power, cable and baud rate ({P.UART_BAUD} 8N2)")

    def _write(self, frame: bytes):
        ser = self._ser
        if ser is None:
            return
        self._last_write = time.monotonic()
        try:
            if self.byte_gap_s:
                for b in frame:
                    ser.write(bytes([b]))
                    ser.flush()
                    time.sleep(self.byte_gap_s)
            else:
                ser.write(frame)
        except (serial.SerialException, OSError) as exc:
            log.warning("write to %s failed: %s", self.url, exc)

    def hello(self) -> P.Hello:
        _, data = self.command(P.CMD_HELLO)
        return data

    def status(self) -> P.Status:
        """A fresh status frame (the reader has already taken note of it)."""
        _, data = self.command(P.CMD_STATUS)
        return data

    def motor(self, on: bool, duty: int = 255):
        if not 0 <= int(duty) <= 255:
            raise ValueError(f"duty must be 0..255, not {duty}")
        self.command(P.CMD_MOTOR, bool(on), int(duty))
        self._config["motor"] = int(duty) if on else None

    def set_trigger(self, n: int):
        """Trigger the camera every n encoder counts (0 = off); the next pulse is n counts from now."""
        if not 0 <= int(n) <= P.TRIGGER_MAX:
            raise ValueError(f"trigger interval must be 0..{P.TRIGGER_MAX} counts, not {n}")
        with self._cv:
            self._triggers.reset(1)
            self._trig_last_k = 0
        self.command(P.CMD_SET_TRIGGER, int(n))
        self._config["trigger"] = int(n)

    def schedule_reject(self, count: int):
        """Pulse the reject output at encoder count `count` (edge counts, continuous across resets)."""
        self.command(P.CMD_SCHEDULE_REJECT, int(count) - self.count_offset)
        with self._cv:
            self._rejects.append(int(count))

    def clear_faults(self):
        self.command(P.CMD_CLEAR_FAULTS)

    def heartbeat(self):
        """Send one heartbeat frame without waiting (seq 0: it never disturbs a command's retries,
        and a lost one is replaced by the next; any valid frame, retries included, also counts)."""
        with self._write_lock:
            self._write(P.encode_command(P.CMD_HEARTBEAT, 0))

    @property
    def faults(self) -> int:
        return self.last_status.faults if self.last_status else 0

    # ---- receive side -------------------------------------------------------------
    def _reader(self):
        while not self._stop.is_set():
            ser = self._ser
            try:
                if ser is None:
                    raise serial.SerialException("port closed")
                data = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError, TypeError) as exc:
                if self._stop.is_set():
                    return
                log.warning("%s dropped (%s); reconnecting", self.url, exc)
                self._reconnect()
                continue
            if data:
                bad = self.decoder.crc_errors + self.decoder.framing_errors
                for frame in self.decoder.feed(data):
                    try:
                        self._dispatch(P.decode_message(frame))
                    except ValueError as exc:
                        log.debug("ignored frame: %s", exc)
                if self.decoder.crc_errors + self.decoder.framing_errors != bad and self.hello_info is not None:
                    # a frame was damaged on the way: if it was an event, find out now, while
                    # the MCU still holds it (a status carries the event head)
                    self._repair.put(("check",))

    def _reconnect(self):
        if not self.reconnect:
            self._stop.set()
            return
        try:
            if self._ser is not None:
                self._ser.close()
        except (OSError, serial.SerialException):
            pass
        self._ser = None
        while not self._stop.is_set():
            time.sleep(0.2)
            try:
                self._open_port()
            except NoBoardError:
                continue
            self.stats["reconnects"] += 1
            self._repair.put(("resync",))
            return

    def _dispatch(self, msg):
        if isinstance(msg, (P.Ack, P.Nak)):
            if msg.seq == 0:
                return                              # a heartbeat's answer
            with self._cv:
                self._answers[msg.seq] = msg
                self._cv.notify_all()
        elif isinstance(msg, P.Hello):
            with self._cv:
                self._data[msg.seq] = msg
        elif isinstance(msg, P.Status):
            if msg.seq:
                with self._cv:
                    self._data[msg.seq] = msg
            self._note_status(msg)
        elif isinstance(msg, P.Event):
            with self._cv:
                # (a reset is recognised by the uptime going back in STATUS, not by the BOOT
                # event: copies and replays of that one can arrive at any time)
                ready, missing = self._events.push(msg.seq, msg)
            for s in missing:
                self._repair.put(("event", s))
            for ev in ready:
                self._deliver_event(ev)
        elif isinstance(msg, P.Trigger):
            with self._cv:
                if self._triggers.expected is None:
                    self._triggers.reset(msg.k)
                ready, missing = self._triggers.push(msg.k, msg)
            for k in missing:
                self._repair.put(("trigger", k))
            for tr in ready:
                self._deliver_trigger(tr)

    def _note_status(self, st: P.Status) -> P.Status:
        with self._cv:
            if self._last_uptime is not None and st.uptime_ms + 50 < self._last_uptime:
                self._on_reset(st)
            self._last_uptime = st.uptime_ms
            if st.count >= self._last_raw_count or st.uptime_ms < 1000:
                self._last_raw_count = st.count
            self.last_status = st
            head = st.event_head
            expected = self._events.expected
        if expected is not None and head != expected and not self._events.held:
            # the newest event(s) got lost on the line: nothing later arrived to show the gap
            ahead = (head - expected) % 256
            if 0 < ahead < 128:
                for i in range(ahead):
                    s = (expected + i) % 256
                    if s not in self._events.missing_since:
                        self._events.missing_since[s] = time.monotonic()
                        self._repair.put(("event", s))
        self._rejects = [c for c in self._rejects if c > st.count + self.count_offset]
        return st

    def _on_reset(self, st):
        """Called with _cv held: the MCU restarted; keep counts continuous, restore settings."""
        before = self._last_uptime
        self._last_uptime = st.uptime_ms if st else 0
        self.count_offset += self._last_raw_count
        self._last_raw_count = 0
        self.stats["resets"] += 1
        self._events.reset(0)
        self._triggers.reset(None)
        self._trig_last_k = 0
        self._repair.put(("restore",))
        self._emit(McuReset(self.count_offset, before))

    def _deliver_event(self, ev: P.Event):
        ms = self._unwrap_ms(ev.ms16)
        if ev.is_gate:
            self._emit(GateEdge(ev.gate, ev.blocked, ev.count + self.count_offset, ms, ev.seq))
        elif ev.is_fault:
            self._emit(FaultEvent(ev.fault_code, P.FAULT_NAMES.get(ev.fault_code, "fault"),
                                  ev.count + self.count_offset, ms))
        elif ev.is_boot and ev.seq == 0 and self._last_uptime is not None and self._last_uptime > 1000:
            pass                                # reset is handled from the status uptime

    def _deliver_trigger(self, tr: P.Trigger, repaired=False):
        step = (tr.k - self._trig_last_k) % 65536
        self._trig_last_k = tr.k
        self._trig_index += step if step else 1
        self._emit(TriggerPulse(self._trig_index, tr.k, tr.count + self.count_offset, repaired))

    def _unwrap_ms(self, ms16: int) -> int:
        ref = self._last_uptime or 0
        delta = (ms16 - ref) & 0xFFFF
        if delta >= 0x8000:
            delta -= 0x10000
        return ref + delta

    def _emit(self, item):
        self.events.put(item)
        if self.on_event:
            try:
                self.on_event(item)
            except Exception:  # a subscriber's bug must not kill the link
                log.exception("on_event callback failed")

    # ---- heartbeat and repairs ----------------------------------------------------
    def _heartbeats(self):
        """Its own thread, so that no command's retries can starve the MCU's failsafe."""
        while not self._stop.wait(self.heartbeat_s / 2):
            # any frame counts as a heartbeat: skip it when a command went out recently (a
            # heartbeat landing while the MCU answers a command would only be dropped)
            if self.auto_heartbeat and self.hello_info is not None and \
                    time.monotonic() - self._last_write >= self.heartbeat_s:
                self.heartbeat()

    def _service(self):
        while not self._stop.is_set():
            try:
                job = self._repair.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                self._do_repair(job)
            except (McuTimeout, CommandRefused) as exc:
                log.warning("link service: %s", exc)

    def _do_repair(self, job):
        """One try per turn: a repair that times out goes back in the queue, so that a more
        urgent one (an event about to leave the MCU's ring) is not kept waiting behind it."""
        kind = job[0]
        tries = job[2] if len(job) > 2 else 0
        if kind in ("event", "trigger"):
            cmd = P.CMD_REPLAY if kind == "event" else P.CMD_GET_TRIGGER
            seqr = self._events if kind == "event" else self._triggers
            try:
                self.stats["replays"] += 1
                self.command(cmd, job[1], retries=1)   # the frame itself arrives before the ACK
            except McuTimeout:
                refused = tries >= 12
            except CommandRefused:
                refused = True
            else:
                refused = False
            if not refused:
                with self._cv:
                    still_missing = job[1] in seqr.missing_since
                if still_missing:
                    # no answer, or the ACK came but the resent frame was damaged: again
                    self._repair.put((kind, job[1], tries + 1))
                return
            if refused:
                self.stats["lost"] += 1
                with self._cv:
                    ready = seqr.give_up(job[1])
                self._emit(LostEvent(kind, job[1]))
                for item in ready:
                    if kind == "event":
                        self._deliver_event(item)
                    else:
                        self._deliver_trigger(item)
        elif kind == "check":
            try:
                self.command(P.CMD_STATUS, retries=2)
            except McuTimeout:
                pass
        elif kind in ("restore", "resync"):
            self._restore()

    def _restore(self):
        """After a reset or reconnect: check the firmware, re-apply trigger, motor and pending rejects."""
        self.hello_info = self.hello()
        if self.hello_info.last_seq:                # (0 after a reset: any seq is new to it)
            with self._cmd_lock:
                self._seq = self.hello_info.last_seq
        st = self.status()
        n = self._config["trigger"]
        if n:
            with self._cv:
                self._triggers.reset(1)
                self._trig_last_k = 0
            self.command(P.CMD_SET_TRIGGER, n)
        for c in list(self._rejects):
            try:
                self.command(P.CMD_SCHEDULE_REJECT, c - self.count_offset)
            except CommandRefused as exc:
                log.warning("reject at %d not restored: %s", c, exc)
        duty = self._config["motor"]
        if duty is not None and not st.faults:
            self.command(P.CMD_MOTOR, True, duty)

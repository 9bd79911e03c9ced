"""Commands to the MCU: sequence numbers, retries with the same seq, the measured round trip, matching answers."""

from __future__ import annotations

import threading
import time
from typing import Protocol

from stripeline.proto import uart as P
from .errors import CommandRefused, McuTimeout


class Wire(Protocol):
    """Where command frames go (the Transport)."""

    def write(self, frame: bytes) -> None: ...


class CommandChannel:
    """Commands block until ACKed (retried with the same seq, which the MCU executes once) and are safe from any
    thread, one at a time. Answers are handed in by the reader thread (`answer`, `data`)."""

    # queries whose data frame must arrive with the ACK (a lost one is asked again, same seq:
    # the MCU answers a repeated query again)
    _WANT_DATA = {P.CMD_HELLO, P.CMD_STATUS}

    def __init__(self, wire: Wire, url: str, *, timeout: float, retries: int) -> None:
        self.retries_sent = 0                  # all commands together
        self.naks = 0
        self.stale_answers = 0                 # answers (and data replies) no command was waiting for: dropped
        self._wire = wire
        self._url = url
        self._timeout = timeout
        self._retries = retries
        self._seq = 0
        self._lock = threading.Lock()          # one command at a time
        self._rtt = timeout / 4                # smoothed command round trip, s
        self._cv = threading.Condition()
        # The one answer table: the (seq, command) in flight and what came for it. An answer is taken only for
        # the command that waits for it, by seq AND command type: a late ACK of an earlier command whose seq
        # came round again (after 255 commands) never answers a later one. So the table holds one entry.
        self._waiting: tuple[int, int] | None = None
        self._answer: P.Ack | P.Nak | None = None
        self._data: P.Hello | P.Status | None = None

    def resume(self, last_seq: int) -> None:
        """Number on from `last_seq`, the MCU's last state-changing command (a seq it has seen is not executed)."""
        with self._lock:
            self._seq = last_seq

    def _next_seq(self) -> int:
        self._seq = self._seq % 255 + 1        # 1..255: 0 means "none" to the MCU
        return self._seq

    def command(self, cmd: int, *args, retries: int | None = None) -> tuple[P.Ack, P.Hello | P.Status | None]:
        """Send one command, wait for its ACK; returns (Ack, data reply or None). Raises on NAK/timeout."""
        retries = self._retries if retries is None else retries
        with self._lock:
            seq = self._next_seq()
            frame = P.encode_command(cmd, seq, *args)
            with self._cv:
                self._waiting, self._answer, self._data = (seq, cmd), None, None
            try:
                for attempt in range(retries):
                    if attempt:
                        self.retries_sent += 1
                    self._wire.write(frame)
                    sent = time.monotonic()
                    # wait a few round trips (as measured), never longer than `timeout`
                    deadline = sent + min(self._timeout, max(0.05, 4.0 * self._rtt))
                    with self._cv:
                        while self._answer is None and time.monotonic() < deadline:
                            self._cv.wait(timeout=max(0.0, deadline - time.monotonic()))
                        ans, data = self._answer, self._data
                        if ans is not None and cmd in self._WANT_DATA and data is None and isinstance(ans, P.Ack):
                            self._answer = None    # the data frame was lost: ask again (same seq)
                    if ans is None or (cmd in self._WANT_DATA and data is None and isinstance(ans, P.Ack)):
                        self._rtt = min(self._timeout, self._rtt * 1.5)
                        continue
                    self._rtt = 0.8 * self._rtt + 0.2 * (time.monotonic() - sent)
                    if isinstance(ans, P.Nak):
                        self.naks += 1
                        raise CommandRefused(f"MCU refused {P.COMMAND_NAMES.get(cmd, cmd)}: {ans.reason}", ans)
                    return ans, data
            finally:
                with self._cv:
                    self._waiting = None
            raise McuTimeout(
                f"no answer from the MCU at {self._url} to {P.COMMAND_NAMES.get(cmd, cmd)} after {retries} "
                f"tries: check power, cable and baud rate ({P.UART_BAUD} 8N2)")

    def hello(self) -> P.Hello:
        return self.command(P.CMD_HELLO)[1]

    def status(self) -> P.Status:
        """A fresh status frame (the reader has already taken note of it)."""
        return self.command(P.CMD_STATUS)[1]

    # ---- the reader thread's side ----

    def answer(self, msg: P.Ack | P.Nak) -> None:
        if msg.seq == 0:
            return                             # a heartbeat's answer
        with self._cv:
            if self._waiting != (msg.seq, msg.command) or self._answer is not None:
                self.stale_answers += 1        # late, duplicate, or another command's: never an answer
                return
            self._answer = msg
            self._cv.notify_all()

    def data(self, msg: P.Hello | P.Status) -> None:
        """A query's reply (it arrives before the ACK, which wakes the waiting command)."""
        want = P.CMD_HELLO if isinstance(msg, P.Hello) else P.CMD_STATUS
        with self._cv:
            if self._waiting != (msg.seq, want):
                self.stale_answers += 1
                return
            self._data = msg

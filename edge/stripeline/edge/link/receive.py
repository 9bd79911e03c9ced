"""The reader thread's side of the link: each message from the MCU goes to the part that waits for it."""

from __future__ import annotations

import time

from stripeline.proto import uart as P
from .commands import CommandChannel
from .counts import CountClock
from .events import EventSink, LinkFault
from .jobs import Repair, RepairQueue
from .sequencing import EventStream
from .session import Session

# The MCU sends a status every TELEMETRY_MS (128 ms) whatever else it does, and answers every heartbeat:
# nothing valid from it for this long means it is dead, unpowered or unplugged (8 telemetry periods, so a
# burst of line noise is not taken for silence).
SILENT_S = 1.0


class Router:
    """A transport.Receiver: answers to the command channel, events and triggers to the event stream, and each
    status to the count clock (a reset restarts the streams and queues a restore), to the stream (its event
    head) and to the session (the rejects the belt has passed). Between reads (`idle`) it hands on the
    service thread's give-ups and watches for silence: the MCU silent for SILENT_S raises LinkFault("silent"),
    its next frame clears it. Every event reaches `sink` from this thread."""

    def __init__(self, commands: CommandChannel, clock: CountClock, stream: EventStream, session: Session,
                 jobs: RepairQueue, sink: EventSink, *, silent_s: float = SILENT_S) -> None:
        self.last_status: P.Status | None = None
        self.last_heard = time.monotonic()     # monotonic s of the newest valid frame
        self.silent = False
        self.silences = 0
        self.silent_s = silent_s
        self._commands = commands
        self._clock = clock
        self._stream = stream
        self._session = session
        self._jobs = jobs
        self._sink = sink

    def message(self, msg: P.Message) -> None:
        self.last_heard = time.monotonic()
        if self.silent:
            self.silent = False
            self._sink(LinkFault("silent", "the MCU answers again", active=False))
        if isinstance(msg, (P.Ack, P.Nak)):
            self._commands.answer(msg)
        elif isinstance(msg, P.Hello):
            self._commands.data(msg)
        elif isinstance(msg, P.Status):
            if msg.seq:                        # (seq 0: the MCU's periodic telemetry)
                self._commands.data(msg)
            self._status(msg)
        elif isinstance(msg, P.Event):
            self._stream.event(msg)
        elif isinstance(msg, P.Trigger):
            self._stream.trigger(msg)

    def idle(self) -> None:
        self._stream.flush()
        quiet = time.monotonic() - self.last_heard
        if not self.silent and self._session.up.is_set() and quiet > self.silent_s:
            self.silent = True
            self.silences += 1
            self._sink(LinkFault("silent", f"the MCU is silent (no status or answer for {quiet:.1f} s, "
                                           f"limit {self.silent_s:g} s): the belt's state is unknown and no "
                                           f"reject can be scheduled; check its power and cable"))

    def damaged(self) -> None:
        if self._session.up.is_set():
            # if the damaged frame was an event, find out now, while the MCU still holds it
            # (a status carries the event head)
            self._jobs.put(Repair("check"))

    def reconnected(self) -> None:
        self._jobs.put(Repair("restore"))

    def ended(self, why: str) -> None:
        """The reader stops for good (the port dropped and reconnecting is off): said, not silent."""
        self._stream.flush()
        self._sink(LinkFault("reader", f"the MCU link stopped: {why}; reconnecting is off, so nothing more "
                                       f"comes from the MCU until the link is opened again"))

    def _status(self, st: P.Status) -> None:
        reset = self._clock.note_status(st)
        if reset is not None:
            self._stream.restart_after_reset()
            self._jobs.put(Repair("restore"))
            self._sink(reset)
        self.last_status = st
        self._stream.note_status(st)
        self._session.passed(self._clock.edge_count(st.count))

"""The reader thread's side of the link: each message from the MCU goes to the part that waits for it."""

from __future__ import annotations

from stripeline.proto import uart as P
from .commands import CommandChannel
from .counts import CountClock
from .events import EventSink
from .jobs import Repair, RepairQueue
from .sequencing import EventStream
from .session import Session


class Router:
    """A transport.Receiver: answers to the command channel, events and triggers to the event stream, and each
    status to the count clock (a reset restarts the streams and queues a restore), to the stream (its event
    head) and to the session (the rejects the belt has passed)."""

    def __init__(self, commands: CommandChannel, clock: CountClock, stream: EventStream, session: Session,
                 jobs: RepairQueue, sink: EventSink) -> None:
        self.last_status: P.Status | None = None
        self._commands = commands
        self._clock = clock
        self._stream = stream
        self._session = session
        self._jobs = jobs
        self._sink = sink

    def message(self, msg: P.Message) -> None:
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

    def damaged(self) -> None:
        if self._session.up.is_set():
            # if the damaged frame was an event, find out now, while the MCU still holds it
            # (a status carries the event head)
            self._jobs.put(Repair("check"))

    def reconnected(self) -> None:
        self._jobs.put(Repair("restore"))

    def _status(self, st: P.Status) -> None:
        reset = self._clock.note_status(st)
        if reset is not None:
            self._stream.restart_after_reset()
            self._jobs.put(Repair("restore"))
            self._sink(reset)
        self.last_status = st
        self._stream.note_head(st.event_head)
        self._session.passed(self._clock.edge_count(st.count))

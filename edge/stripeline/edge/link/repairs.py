"""The link's service thread: asks the MCU again for lost events and triggers, checks its status, restores it."""

from __future__ import annotations

import logging
import queue
import threading

from stripeline.proto import uart as P
from .commands import CommandChannel
from .errors import CommandRefused, McuTimeout, WrongFirmwareError
from .events import LinkFault
from .jobs import Repair, RepairQueue
from .sequencing import EventStream
from .session import Session

log = logging.getLogger(__name__)

GIVE_UP_AFTER = 12                             # unanswered asks for one seq before it counts as lost


class RepairService:
    """Works off the RepairQueue, one try per job and turn: a repair that times out goes back in the queue, so
    that a more urgent one (an event about to leave the MCU's ring) is not kept waiting behind it."""

    def __init__(self, jobs: RepairQueue, commands: CommandChannel, stream: EventStream, session: Session) -> None:
        self.replays = 0                       # asks sent (REPLAY and GET_TRIGGER)
        self._jobs = jobs
        self._commands = commands
        self._stream = stream
        self._session = session

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                job = self._jobs.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                self._do(job)
            except (McuTimeout, CommandRefused) as exc:
                log.warning("link service: %s", exc)
                if job.kind == "restore" and isinstance(exc, McuTimeout):
                    # the MCU is back but slow (or gone again): its settings are not given up on
                    self._jobs.put(Repair("restore", tries=job.tries + 1))
            except WrongFirmwareError as exc:
                # after a reconnect or reset another board answers: no heartbeat, no setting goes to it
                self._session.up.clear()
                log.error("link service: %s", exc)
                self._stream.fault(LinkFault("firmware", f"{exc}; the link sends it nothing more"))

    def _do(self, job: Repair) -> None:
        if job.kind in ("event", "trigger"):
            self._ask_again(job)
        elif job.kind == "check":
            try:
                self._commands.command(P.CMD_STATUS, retries=2)   # the reader notes its event head
            except McuTimeout:
                pass
        elif job.kind == "restore":
            self._session.restore()

    def _ask_again(self, job: Repair) -> None:
        cmd = P.CMD_REPLAY if job.kind == "event" else P.CMD_GET_TRIGGER
        try:
            self.replays += 1
            self._commands.command(cmd, job.seq, retries=1)       # the frame itself arrives before the ACK
        except McuTimeout:
            gone = job.tries >= GIVE_UP_AFTER
        except CommandRefused:
            gone = True                                           # a NAK (E_GONE): the MCU no longer has it
        else:
            gone = False
        if gone:
            self._stream.give_up(job.kind, job.seq)
        elif self._stream.still_missing(job.kind, job.seq):
            # no answer, or the ACK came but the resent frame was damaged: again
            self._jobs.put(Repair(job.kind, job.seq, job.tries + 1))

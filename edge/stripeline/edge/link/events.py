"""What the MCU link delivers (gate edges, trigger pulses, colour captures, faults, resets, lost events) and the sinks they go to."""

from __future__ import annotations

import logging
import queue
from dataclasses import dataclass
from typing import Protocol

log = logging.getLogger(__name__)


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


@dataclass(frozen=True)
class CaptureEvent:
    """The colour head's trigger (projector flash + camera exposure) fired at encoder `count`, for the part whose
    centre passed the entry gate at `entry_centre` (the midpoint of gate A's blocked and cleared counts, within a
    count: `count` less the gate-to-head distance in force). Counts are edge counts, like GateEdge's."""

    count: int
    ms: int
    seq: int
    entry_centre: int


@dataclass(frozen=True)
class CaptureMissed:
    """A part that got no colour capture: `reason` "queue full" (the MCU's schedule table, shared with the
    rejects, had no free slot when the part cleared gate A) or "late" (its centre had passed the head by then:
    a part longer than twice the gate-to-head distance). `count` is the count the capture was due at,
    `entry_centre` the part's gate-A midpoint as for CaptureEvent."""

    reason: str
    count: int
    ms: int
    seq: int
    entry_centre: int


@dataclass(frozen=True)
class FaultEvent:
    """A fault the MCU latched (it stopped the motor): its code, name, encoder count and MCU time."""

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


@dataclass(frozen=True)
class LinkFault:
    """Something wrong with the link itself (not latched by the MCU): `key` names the condition ("silent",
    "repairs", "stale", "overflow", "start", "reader"), `active` False when it has cleared, `text` says what
    happened and what it means for the parts."""

    key: str
    text: str
    active: bool = True


LinkEvent = GateEdge | TriggerPulse | CaptureEvent | CaptureMissed | FaultEvent | McuReset | LostEvent | LinkFault


class EventSink(Protocol):
    """Takes the link's events, in order, on the link's threads: it must return quickly and never call the link's
    commands (their answers arrive on the thread that is waiting for it)."""

    def __call__(self, event: LinkEvent) -> None: ...


class EventQueue(queue.Queue):
    """The link's own sink when the caller gives none (`link.events`, drained by its reader with `get`):
    bounded, so a link nobody reads from keeps the newest EVENTS_MAX events; the older ones are dropped and
    counted in `dropped`, and the next `get` after a drop returns a LinkFault("overflow") saying how many, so
    that its reader learns that events are missing. Filled from the link's reader thread only."""

    EVENTS_MAX = 10_000

    def __init__(self, maxsize: int = EVENTS_MAX) -> None:
        super().__init__(maxsize)
        self.dropped = 0
        self._unreported = 0

    def __call__(self, event: LinkEvent) -> None:
        while True:
            try:
                self.put_nowait(event)
                return
            except queue.Full:
                try:
                    super().get(False)
                    with self.mutex:
                        self.dropped += 1
                        self._unreported += 1
                except queue.Empty:
                    pass

    def get(self, block: bool = True, timeout: float | None = None):
        with self.mutex:
            n, self._unreported = self._unreported, 0
        if n:
            return LinkFault("overflow", f"link.events overflowed: {n} events dropped unread ({self.dropped} "
                                         f"in all; it keeps {self.maxsize}): read it faster or give on_event")
        return super().get(block, timeout)

    def get_nowait(self):
        return self.get(False)


def guarded(sink: EventSink) -> EventSink:
    """`sink`, with its exceptions logged: a subscriber's bug must not kill the link's threads."""

    def deliver(event: LinkEvent) -> None:
        try:
            sink(event)
        except Exception:  # any bug of the subscriber's, by design
            log.exception("on_event callback failed")

    return deliver

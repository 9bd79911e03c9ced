"""The daemon's side of the MCU link (issue 3's McuLink): events to the daemon, rejects and motor from it."""

from __future__ import annotations

import collections
import logging
import threading
import time

from stripeline.proto import uart as P

from ..link import (CaptureEvent, CaptureMissed, FaultEvent, GateEdge, LinkEvent, LinkFault, LostEvent, McuError,
                    McuLink, McuReset, TriggerPulse)
from .config import StationConfig
from .ports import McuEvents

log = logging.getLogger(__name__)


class DaemonEvents:
    """The link's event sink on the daemon's side: turns the link's events into daemon calls (gate A edges open
    part windows, trigger pulses pair frames, faults are shown) and counts lost ones. Events that arrive before
    a daemon attaches are held (between opening the link and starting the daemon, a few seconds): the newest
    HELD_MAX of them, the older ones dropped, counted in `held_dropped` and raised as a fault at attach.

    While the link says the MCU is silent (LinkFault "silent") the station takes no parts: an entry-gate edge
    that opens a window is not passed on (counted in `gates_refused`), and the fault is shown until the MCU
    answers again (then it is cleared)."""

    HELD_MAX = 10_000

    def __init__(self) -> None:
        self.daemon: McuEvents | None = None
        self.lost = {"event": 0, "trigger": 0}
        self.held_dropped = 0
        self.silent = False
        self.gates_refused = 0
        self.link_faults: dict[str, str] = {}  # key -> text of the link faults now active
        self._held: collections.deque[LinkEvent] = collections.deque()
        self.captures = 0      # CAPTURE events delivered: the colour camera's frame k is the k-th of them
        self._lock = threading.Lock()
        self._order = threading.Lock()         # one delivery at a time, held ones before live ones

    def __call__(self, item: LinkEvent) -> None:
        if isinstance(item, LinkFault):
            self._note_link_fault(item)
        with self._lock:
            d = self.daemon
            if d is None:
                if len(self._held) >= self.HELD_MAX:
                    self._held.popleft()
                    self.held_dropped += 1
                self._held.append(item)
                return
        with self._order:
            self._deliver(item, d)

    def attach(self, daemon: McuEvents, before: list[LinkEvent] = ()) -> None:
        """Attach `daemon`; `before` (events from before the link opened, see McuAdapter) go first, then what
        was held, then the live events: in that order, one at a time (the link's thread waits meanwhile)."""
        with self._order:
            if self.held_dropped:
                daemon.on_fault(f"{self.held_dropped} MCU events were dropped before the daemon attached (it "
                                f"holds {self.HELD_MAX}): parts and frames of that time may be missing")
            items = list(before)
            while True:
                for item in items:
                    self._deliver(item, daemon)
                with self._lock:
                    if not self._held:
                        self.daemon = daemon
                        return
                    items, self._held = list(self._held), collections.deque()

    def detach(self) -> None:
        with self._lock:
            self.daemon = None

    def _note_link_fault(self, item: LinkFault) -> None:
        if item.key == "silent":
            self.silent = item.active
        if item.active:
            self.link_faults[item.key] = item.text
        else:
            self.link_faults.pop(item.key, None)

    def _deliver(self, item: LinkEvent, d: McuEvents) -> None:
        if isinstance(item, TriggerPulse):
            d.on_trigger(item.index, item.count)
        elif isinstance(item, GateEdge):
            if item.gate == "A":            # the entry gate opens and closes windows; B only confirms exit
                if item.blocked and self.silent:
                    self.gates_refused += 1
                    return
                d.on_gate(item.blocked, item.count)
        elif isinstance(item, CaptureEvent):
            self.captures += 1
            d.on_capture(self.captures, item.count)
        elif isinstance(item, CaptureMissed):
            d.on_capture_missed(item.count, item.reason)
        elif isinstance(item, FaultEvent):
            d.on_fault(f"MCU fault: {item.name} (code {item.code}) at count {item.count}")
        elif isinstance(item, McuReset):
            d.on_fault(f"MCU reset detected; counts continue from {item.count_offset}")
            on_reset = getattr(d, "on_mcu_reset", None)   # (optional: a daemon with no hardware trigger to re-pair)
            if on_reset is not None:
                on_reset()
        elif isinstance(item, LostEvent):
            self.lost[item.kind] = self.lost.get(item.kind, 0) + 1
            if item.kind == "event":
                d.on_fault(f"an MCU event (seq {item.seq}) was lost: a gate edge may be missing")
        elif isinstance(item, LinkFault):
            text = SILENT_FAULT if item.key == "silent" else f"MCU link: {item.text}"
            if item.active:
                d.on_fault(text)
            elif item.key == "silent":
                d.on_fault_cleared(SILENT_FAULT)


SILENT_FAULT = ("MCU silent: no status or answer from the conveyor MCU; the station takes no parts (no reject "
                "could be fired) until it answers again: check its power and cable")


def start_report(status, history: list, edge_count, gate_to_laser: int, padding: int,
                 first_count: int) -> tuple[list[LinkEvent], str | None]:
    """What a daemon starting on a running MCU can still take, and what it must say it missed. `status` is the
    MCU as the link found it, `history` its events from before (the last EVENT_SLOTS, oldest first).

    A part that entered gate A at count b reaches the laser at b + gate_to_laser: if that is (padding
    included) after `first_count`, the first frame this daemon takes, its entry edges are handed on and the
    part is measured whole; otherwise it is named in the fault as missed. Entries before the oldest event the
    MCU still holds are unknown, and the fault gives that count range."""
    if status is None:
        return [], None
    # the MCU still holds every event since its boot (BOOT is seq 0): nothing before them is unknown
    complete = status.event_head <= P.EVENT_SLOTS
    if complete and not any(isinstance(e, GateEdge) for e in history):
        return [], None                        # a freshly booted MCU: no part entered before this link
    now = edge_count(status.count)
    edges = [e for e in history if isinstance(e, GateEdge) and e.gate == "A"]
    take: list[LinkEvent] = []
    missed: list[int] = []
    for e in edges:
        if e.blocked:
            whole = e.count + gate_to_laser - padding >= first_count
            (take if whole else missed).append(e if whole else e.count)
        elif take and isinstance(take[-1], GateEdge) and take[-1].blocked:
            take.append(e)                     # the clear edge of a part being taken
    oldest = min((e.count for e in history if isinstance(e, (GateEdge, FaultEvent))), default=now)
    unknown_from = max(0, oldest - gate_to_laser - padding)
    # (kept under the fault list's 300 characters: the counts are what an operator needs)
    text = (f"started on a running MCU at count {now}{' (gate A blocked)' if not status.gate_a_clear else ''}: "
            f"parts past the laser before it not seen")
    if not complete:
        text += f"; entries between counts {unknown_from} and {oldest} are unknown"
    if missed:
        text += f"; entries at counts {missed[:4]} had reached the laser: not measured"
    if take:
        text += f"; {sum(1 for e in take if e.blocked)} earlier entry(ies) measured"
    return take, text


class McuAdapter:
    """Opens the link, sets the trigger interval, starts the belt (if `autostart`); `events` (the link's sink)
    hands the link's events to the attached daemon. The MCU's periodic status gives timestamped counts (for
    free-running cameras and the belt speed) and error counters; the daemon's heartbeat goes out while it is
    healthy, and a heartbeat fault is recovered from (if `auto_recover`)."""

    def __init__(self, link: McuLink, config: StationConfig, events: DaemonEvents) -> None:
        self.link = link
        self.config = config
        self.events = events
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._clock_offset: float | None = None    # host monotonic s minus MCU uptime s (minimum seen)
        self.rejects_refused = 0
        self.recoveries = 0
        self.missed_heartbeats = 0
        self._last_recover = 0.0

    @classmethod
    def open(cls, url: str, config: StationConfig) -> "McuAdapter":
        # The heartbeat is the daemon's, not the link's: it is sent only while the processing thread is alive
        # and turning, so a hung daemon stops the belt (no part passes uninspected). The firmware stops the
        # belt 400 ms after the last one; until the daemon attaches, the link's own heartbeat keeps it alive.
        events = DaemonEvents()
        # its reader at the processing thread's priority: a part's closing frame waits for its trigger report
        link = McuLink(url, heartbeat_s=min(config.heartbeat_s, 0.15), on_event=events,
                       reader_nice=config.processing_nice).open()
        try:
            link.clear_faults()
            link.set_trigger(config.trigger_interval)
            # the colour head's trigger: fired by the MCU at each part's centre + gate_to_head (issue 14)
            link.set_capture_distance(config.colour["gate_to_head"] if config.colour is not None else 0)
            if config.autostart:
                link.motor(True, config.duty)
        except McuError:
            link.close()
            raise
        return cls(link, config, events)

    @property
    def daemon(self) -> McuEvents | None:
        """The attached daemon, or None."""
        return self.events.daemon

    @property
    def lost(self) -> dict[str, int]:
        """Events and triggers the MCU no longer had when asked again."""
        return self.events.lost

    # ---- daemon side ----

    def attach(self, daemon: McuEvents) -> None:
        self.detach()                              # (a restart: the old threads end, the stop flag is cleared)
        self._stop.clear()
        link = self.link
        take, text = start_report(link.start_status, link.start_history, link.edge_count,
                                  self.config.gate_to_laser, self.config.padding, self._first_count())
        if text:
            daemon.on_fault(text)
        self.events.attach(daemon, before=take)
        self.link.auto_heartbeat = False
        for target, name in ((self._poll_status, "mcu-status"), (self._heartbeat, "mcu-heartbeat")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def detach(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2)
        self._threads.clear()
        self.events.detach()

    def _first_count(self) -> int:
        """The count of the first frame the daemon can take: the first trigger after the belt's count now."""
        st = self.link.last_status or self.link.start_status
        return self.link.edge_count(st.count) + self.config.trigger_interval if st else 0

    @property
    def taking_parts(self) -> bool:
        """False while the MCU is silent: no window opens, and status says so."""
        return not self.events.silent

    def schedule_reject(self, count: int) -> None:
        try:
            self.link.schedule_reject(count)
        except McuError as exc:
            # too late, or all reject slots busy: the part is not diverted, and the dashboard must say so
            self.rejects_refused += 1
            d = self.daemon
            if d is not None:
                d.on_fault(f"reject at count {count} not scheduled: {exc}")

    def motor(self, on: bool) -> None:
        if on:
            self.link.clear_faults()   # a latched fault (heartbeat, jam) refuses the motor until cleared
        self.link.motor(on, self.config.duty)

    def info(self) -> dict:
        h = self.link.hello_info
        st = self.link.last_status
        return {"url": self.link.url, "firmware": f"{h.banner} {h.fw_version[0]}.{h.fw_version[1]}" if h else None,
                "link": dict(self.link.stats), "rejects_refused": self.rejects_refused, "recoveries": self.recoveries,
                "heartbeats_withheld": self.missed_heartbeats, "lost": dict(self.lost),
                "held_dropped": self.events.held_dropped, "silent": self.events.silent,
                "taking_parts": self.taking_parts, "quiet_s": round(self.link.quiet_s, 2),
                "gates_refused": self.events.gates_refused, "link_faults": dict(self.events.link_faults),
                # (what the MCU last said: unknown while it is silent)
                "motor_on": bool(st.motor_on) if st and not self.events.silent else None,
                "faults_latched": st.faults if st else None,
                "rejects_pending": st.rejects_pending if st else None, "rejects_fired": st.rejects_fired if st else None}

    def close(self) -> None:
        self.detach()
        try:
            self.link.motor(False, 0)   # leave the belt stopped, not running without its daemon
        except McuError as exc:
            log.warning("could not stop the belt on close: %s", exc)
        finally:
            self.link.close()

    # ---- the adapter's threads ----

    def _heartbeat(self) -> None:
        period = min(self.config.heartbeat_s, 0.15)
        while not self._stop.wait(period):
            d = self.daemon
            if d is None or not d.healthy():
                self.missed_heartbeats += 1      # on purpose: the MCU will stop the belt
                continue
            self.link.heartbeat()

    def _poll_status(self) -> None:
        last_uptime = None
        while not self._stop.wait(0.02):
            st = self.link.last_status
            d = self.daemon
            if st is None or d is None or st.uptime_ms == last_uptime:
                continue
            last_uptime = st.uptime_ms
            now = time.monotonic()
            # MCU uptime -> host clock: the smallest (arrival - uptime) is the one with the least delay
            offset = now - st.uptime_ms / 1000.0
            if self._clock_offset is None or offset < self._clock_offset or offset > self._clock_offset + 1.0:
                self._clock_offset = offset   # (a jump of over 1 s is an MCU reset: start again)
            t_us = int((self._clock_offset + st.uptime_ms / 1000.0) * 1e6)
            d.on_count(t_us, self.link.edge_count(st.count))
            d.counters.serial_errors = st.crc_errors + st.framing_errors + st.overruns + self.link.line_errors
            if st.faults & 1 and d.running and d.healthy() and self.config.auto_recover and now - self._last_recover > 2.0:
                self._recover(d)

    def _recover(self, d: McuEvents) -> None:
        """A heartbeat fault (the edge was slow to answer, the belt stopped safely): once the link answers
        again, clear it and restart the belt. Counted and shown; a jam or other fault is left for a person."""
        self._last_recover = time.monotonic()
        try:
            self.link.clear_faults()
            self.link.motor(True, self.config.duty)
        except McuError as exc:
            log.warning("recovering from the heartbeat fault failed: %s", exc)
            return
        self.recoveries += 1
        d.on_fault(f"belt restarted after a heartbeat fault ({self.recoveries} so far)")

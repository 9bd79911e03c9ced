"""The daemon's side of the MCU link (issue 3's McuLink): events to the daemon, rejects and motor from it."""

from __future__ import annotations

import collections
import logging
import threading
import time

from ..link import FaultEvent, GateEdge, LinkEvent, LostEvent, McuError, McuLink, McuReset, TriggerPulse
from .config import StationConfig
from .ports import McuEvents

log = logging.getLogger(__name__)


class DaemonEvents:
    """The link's event sink on the daemon's side: turns the link's events into daemon calls (gate A edges open
    part windows, trigger pulses pair frames, faults are shown) and counts lost ones. Events that arrive before
    a daemon attaches are held (between opening the link and starting the daemon, a few seconds): the newest
    HELD_MAX of them, the older ones dropped and counted in `held_dropped`."""

    HELD_MAX = 10_000

    def __init__(self) -> None:
        self.daemon: McuEvents | None = None
        self.lost = {"event": 0, "trigger": 0}
        self.held_dropped = 0
        self._held: collections.deque[LinkEvent] = collections.deque()
        self._lock = threading.Lock()

    def __call__(self, item: LinkEvent) -> None:
        with self._lock:
            if self.daemon is None:
                if len(self._held) >= self.HELD_MAX:
                    self._held.popleft()
                    self.held_dropped += 1
                self._held.append(item)
                return
        self._deliver(item)

    def attach(self, daemon: McuEvents) -> None:
        with self._lock:
            self.daemon = daemon
            held, self._held = self._held, collections.deque()
        for item in held:
            self._deliver(item)

    def detach(self) -> None:
        with self._lock:
            self.daemon = None

    def _deliver(self, item: LinkEvent) -> None:
        d = self.daemon
        if d is None:
            return
        if isinstance(item, TriggerPulse):
            d.on_trigger(item.index, item.count)
        elif isinstance(item, GateEdge):
            if item.gate == "A":            # the entry gate opens and closes windows; B only confirms exit
                d.on_gate(item.blocked, item.count)
        elif isinstance(item, FaultEvent):
            d.on_fault(f"MCU fault: {item.name} (code {item.code}) at count {item.count}")
        elif isinstance(item, McuReset):
            d.on_fault(f"MCU reset detected; counts continue from {item.count_offset}")
        elif isinstance(item, LostEvent):
            self.lost[item.kind] = self.lost.get(item.kind, 0) + 1
            if item.kind == "event":
                d.on_fault(f"an MCU event (seq {item.seq}) was lost: a gate edge may be missing")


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
        link = McuLink(url, heartbeat_s=min(config.heartbeat_s, 0.15), on_event=events).open()
        try:
            link.clear_faults()
            link.set_trigger(config.trigger_interval)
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
        self.events.attach(daemon)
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
                "held_dropped": self.events.held_dropped,
                "motor_on": bool(st.motor_on) if st else None, "faults_latched": st.faults if st else None,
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
            d.on_count(t_us, st.count + self.link.count_offset)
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

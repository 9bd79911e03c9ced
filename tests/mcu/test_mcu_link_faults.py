"""Issue 12's link items over a scripted port: answers matched by seq and command, the silence watchdog,
bounded repairs, stale replays refused, uptime and encoder wraps, bounded events from one thread."""

import struct
import sys
import threading
import time
from pathlib import Path

from stripeline.edge.link import GateEdge, LinkFault, LostEvent, McuLink, McuReset, TriggerPulse  # noqa: E402
from stripeline.edge.link.events import EventQueue  # noqa: E402
from stripeline.proto import uart as P  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from test_mcu_link import STATUS, ScriptedMcu, wait_for  # noqa: E402


def scripted(port, **kw):
    return McuLink("fake://mcu", open_port=lambda url, baudrate: port, **kw)


class Mcu(ScriptedMcu):
    """ScriptedMcu with a status the test sets (uptime, count, trigger k, event head), and hooks for answers."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.uptime = 1000
        self.count = 0
        self.trigger_k = 0
        self.trigger_n = 4
        self.silent = False
        self.nak = {}                            # command -> error code to NAK it with
        self.late_ack = {}                       # command -> number of extra ACKs it gets later

    def status_frame(self, seq=0):
        return P.encode_frame(P.MSG_STATUS, seq, STATUS.pack(
            self.uptime & 0xFFFFFFFF, self.count & 0xFFFFFFFF, 0, 0x0C, 0, 0, 0, self.trigger_n, self.trigger_k & 0xFFFF,
            0, 0, self.event_head & 0xFF, 0, 0, 0, 0))

    def telemetry(self):
        self._send(self.status_frame())

    def trigger(self, k, count):
        self._send(P.encode_frame(P.MSG_TRIGGER, k & 0xFF, struct.pack("<HI", k & 0xFFFF, count & 0xFFFFFFFF)))

    def event(self, seq, kind, count, ms=0):
        frame = P.encode_frame(P.MSG_EVENT, seq & 0xFF, struct.pack("<BIH", kind, count & 0xFFFFFFFF, ms & 0xFFFF))
        self.held[seq & 0xFF] = frame
        self._send(frame)

    def _answer(self, f):
        if self.silent:
            return
        if f.type in self.nak:
            self._send(P.encode_frame(P.MSG_NAK, f.seq, bytes([f.type, self.nak[f.type]])))
            return
        if f.type == P.CMD_STATUS:
            self._send(self.status_frame(f.seq))
            self._send(P.encode_frame(P.MSG_ACK, f.seq, bytes([f.type])))
            return
        if f.type == P.CMD_GET_TRIGGER:
            self._send(P.encode_frame(P.MSG_NAK, f.seq, bytes([f.type, P.E_GONE])))
            return
        if self.late_ack.get(f.type):
            self.late_ack[f.type] -= 1
            self.stale = P.encode_frame(P.MSG_ACK, f.seq, bytes([f.type]))    # sent later, by the test
            return
        super()._answer(f)


# ---- item 4: answers matched by seq AND command ----

def test_a_late_duplicate_motor_ack_does_not_turn_a_refused_reject_into_success():
    port = Mcu()
    with scripted(port, timeout=0.05, retries=1) as link:
        port.late_ack[P.CMD_MOTOR] = 1
        try:
            link.motor(True, 200)               # unanswered in time: McuTimeout
        except Exception:
            pass
        port._send(port.stale)                  # ... its ACK arrives late, after the link gave up
        time.sleep(0.05)
        for _ in range(254):                    # the seq numbering comes round to the MOTOR's seq again
            link.status()
        port.nak[P.CMD_SCHEDULE_REJECT] = P.E_LATE
        try:
            link.schedule_reject(10)
            refused = False
        except Exception as exc:
            refused = "passed" in str(exc)
        assert refused, "the stale MOTOR ACK was taken as the reject's answer"
        assert link.stats["stale_answers"] >= 1


def test_duplicate_answers_are_discarded_and_counted():
    port = Mcu()
    with scripted(port, timeout=0.2) as link:
        link.clear_faults()
        dup = P.encode_frame(P.MSG_ACK, 200, bytes([P.CMD_MOTOR]))
        for _ in range(1000):                   # answers to no command in flight: never stored
            port._send(dup)
        assert wait_for(lambda: link.stats["stale_answers"] >= 1000)
        link.clear_faults()                     # still works


# ---- item 5: the MCU falling silent is a fault, cleared when it answers again ----

def test_a_silent_mcu_raises_a_fault_that_clears_when_it_answers_again():
    port = Mcu()
    got = []
    with scripted(port, on_event=got.append, silent_s=0.3) as link:
        stop = threading.Event()

        def telemetry():                        # the firmware's status every 128 ms, until it dies
            while not stop.wait(0.128):
                if not port.silent:
                    port.uptime += 128
                    port.telemetry()

        t = threading.Thread(target=telemetry, daemon=True)
        t.start()
        time.sleep(0.6)
        assert not link.silent and not [e for e in got if isinstance(e, LinkFault)]
        port.silent = True                      # kill -9: nothing more on the line
        assert wait_for(lambda: link.silent, 2.0)
        faults = [e for e in got if isinstance(e, LinkFault) and e.key == "silent"]
        assert len(faults) == 1 and faults[0].active and "silent" in faults[0].text
        port.silent = False
        assert wait_for(lambda: not link.silent, 2.0)
        stop.set()
        t.join()
    silent = [e for e in got if isinstance(e, LinkFault) and e.key == "silent"]
    assert [e.active for e in silent] == [True, False]
    assert link.stats["silences"] == 1


# ---- item 6: repairs bounded, stale replays refused, wraps ----

def test_one_trigger_far_ahead_queues_a_bounded_number_of_repairs_and_is_a_fault():
    port = Mcu()
    got = []
    with scripted(port, on_event=got.append) as link:
        link.set_trigger(4)
        port.trigger(1, 4)
        assert wait_for(lambda: any(isinstance(e, TriggerPulse) for e in got))
        port.trigger(32_001, 128_004)           # CRC-valid, 32,000 ahead
        time.sleep(0.5)
        asks = sum(1 for c, _ in port.asked if c == P.CMD_GET_TRIGGER)
        stats = link.stats
    assert asks <= 255 and stats["repairs_queued"] <= 256, (asks, stats)
    assert stats["refused"] >= 1
    assert any(isinstance(e, LinkFault) and e.key == "stale" for e in got)
    assert [e.k for e in got if isinstance(e, TriggerPulse)] == [1]       # never delivered


def test_a_real_trigger_gap_beyond_the_mcus_reach_is_given_up_at_once_not_asked_32000_times():
    port = Mcu()
    got = []
    with scripted(port, on_event=got.append) as link:
        link.set_trigger(4)
        port.trigger(1, 4)
        assert wait_for(lambda: any(isinstance(e, TriggerPulse) for e in got))
        port.trigger_k = 32_000                 # the status confirms: the MCU did fire 32,000 (a stalled reader)
        link.status()
        port.trigger(32_001, 128_004)
        assert wait_for(lambda: [e.k for e in got if isinstance(e, TriggerPulse)][-1:] == [32_001], 3.0), got[-5:]
        asks = sum(1 for c, _ in port.asked if c == P.CMD_GET_TRIGGER)
        stats = link.stats
    assert asks <= 256 and stats["repairs_peak"] <= 257, (asks, stats)   # the MCU's reach (255), +1
    assert any(isinstance(e, LinkFault) and e.key == "repairs" for e in got)
    pulses = [e for e in got if isinstance(e, TriggerPulse)]
    assert pulses[-1].index == 32_001                  # the pulses given up still take their numbers


def test_an_event_replayed_from_long_ago_is_refused_not_delivered():
    port = Mcu(event_head=1)
    got = []
    with scripted(port, on_event=got.append) as link:
        for s in range(1, 131):                 # 130 events, each delivered once
            port.event(s, P.EVK_GATE | (P.EVK_BLOCKED if s % 2 else 0), 100 * s)
            port.event_head = s + 1
            if s % 8 == 0:
                link.status()
        assert wait_for(lambda: len([e for e in got if isinstance(e, GateEdge)]) == 130, 5.0)
        link.status()
        old = P.encode_frame(P.MSG_EVENT, 1, struct.pack("<BIH", P.EVK_GATE | P.EVK_BLOCKED, 100, 100))
        port._send(old)                          # seq 1 again, 130 seqs back (126 "ahead" mod 256)
        time.sleep(0.3)
        stats = link.stats
    edges = [e for e in got if isinstance(e, GateEdge)]
    assert len(edges) == 130 and [e.seq for e in edges] == [s % 256 for s in range(1, 131)]
    assert stats["refused"] == 1
    assert any(isinstance(e, LinkFault) and e.key == "stale" for e in got)
    assert not [e for e in got if isinstance(e, LostEvent)]


def test_the_uptime_wrap_is_not_a_reset_and_the_encoder_wrap_runs_on():
    port = Mcu()
    port.uptime = (1 << 32) - 300               # 49.7 days up, 300 ms before the u32 wrap
    port.count = (1 << 32) - 500                # and the encoder 500 counts before its own
    got = []
    with scripted(port, on_event=got.append) as link:
        start = link.edge_count(port.count)
        counts = []
        for _ in range(8):                      # both wrap half way
            port.uptime += 100
            port.count += 128
            st = link.status()
            counts.append(link.edge_count(st.count))
        port.event(1, P.EVK_GATE | P.EVK_BLOCKED, port.count - 10)   # an event from after the wrap
        assert wait_for(lambda: any(isinstance(e, GateEdge) for e in got))
        stats = link.stats
    assert not [e for e in got if isinstance(e, McuReset)] and stats["resets"] == 0
    assert stats["uptime_wraps"] == 1 and stats["count_wraps"] == 1
    assert counts == [start + 128 * (i + 1) for i in range(8)]        # monotonic through 2^32
    edge = [e for e in got if isinstance(e, GateEdge)][0]
    assert edge.count == counts[-1] - 10 and edge.count > 1 << 32


def test_a_reset_is_still_a_reset():
    port = Mcu()
    port.uptime, port.count = 50_000, 9_000
    got = []
    with scripted(port, on_event=got.append) as link:
        link.status()
        port.uptime, port.count = 20, 3
        link.status()
        assert wait_for(lambda: any(isinstance(e, McuReset) for e in got))
        assert link.edge_count(3) == 9_000          # the new life continues from the old one's last count
        assert link.edge_count(10) == 9_007


def test_a_reset_of_a_firmware_that_starts_near_the_wrap_continues_the_counts():
    port = Mcu()
    port.uptime, port.count = (1 << 32) - 4000, (1 << 32) - 4096 + 3000
    got = []
    with scripted(port, on_event=got.append) as link:
        before = link.edge_count(link.status().count)
        port.uptime, port.count = (1 << 32) - 4096 + 40, (1 << 32) - 4096 + 2     # power-on again
        after = link.edge_count(link.status().count)
        assert wait_for(lambda: any(isinstance(e, McuReset) for e in got))
    assert after == before                         # no jump of 2^32 - 4096


# ---- item 7: events from one thread, bounded ----

def test_events_reach_the_sink_from_the_reader_thread_only_even_when_given_up():
    port = Mcu(event_head=1)
    threads = set()

    def sink(event):
        threads.add(threading.current_thread().name)

    with scripted(port, on_event=sink):
        port.event(1, P.EVK_GATE | P.EVK_BLOCKED, 10)
        port.emit(2, P.EVK_GATE, 20, line=False)     # held by the MCU, lost on the line
        del port.held[2]                              # ... and gone before the replay: given up by the service
        port.event(3, P.EVK_GATE | P.EVK_BLOCKED, 30)
        time.sleep(0.5)
    assert threads == {"mcu-reader"}


def test_the_links_own_event_queue_overflow_is_counted_and_a_fault():
    port = Mcu(event_head=1)
    with scripted(port) as link:
        link.events = EventQueue(maxsize=5)           # (the link fills its sink from the reader thread)
        link._router._sink = link.events
        link._stream._sink = link.events
        for s in range(1, 21):
            port.event(s, P.EVK_GATE | (P.EVK_BLOCKED if s % 2 else 0), 10 * s)
        assert wait_for(lambda: link.events.dropped >= 15)
        got = [link.events.get() for _ in range(link.events.qsize())]
    assert any(isinstance(e, LinkFault) and e.key == "overflow" for e in got)


# ---- a port that drops with reconnecting off ----

def test_reconnect_off_ends_the_reader_with_a_fault_not_silently():
    got = []

    class Dropping(Mcu):
        dropped = False

        def read(self, size=1):
            if self.dropped:
                raise OSError("device unplugged")
            return super().read(size)

    port = Dropping()
    with scripted(port, on_event=got.append, reconnect=False) as link:
        port.dropped = True
        assert wait_for(lambda: any(isinstance(e, LinkFault) and e.key == "reader" for e in got))
        reader = [t for t in link._threads if t.name == "mcu-reader"]
        assert reader and wait_for(lambda: not reader[0].is_alive())   # it ended, and said so first
    fault = [e for e in got if isinstance(e, LinkFault) and e.key == "reader"][0]
    assert "device unplugged" in fault.text and "reconnecting is off" in fault.text


def test_restore_after_a_reset_checks_the_banner_again():
    port = Mcu()
    got = []
    with scripted(port, on_event=got.append) as link:
        link.status()
        port.banner = "blinky-1.0"              # another board on the port now, freshly booted
        port.uptime = 5
        port.telemetry()
        assert wait_for(lambda: any(isinstance(e, LinkFault) and e.key == "firmware" for e in got))
        fault = [e for e in got if isinstance(e, LinkFault) and e.key == "firmware"][0]
        assert "'blinky-1.0'" in fault.text
        sent = len(port.asked)
        time.sleep(0.3)                         # no heartbeat goes to it any more
        assert not [c for c, _ in port.asked[sent:] if c == P.CMD_HEARTBEAT]


def test_a_restarted_mcus_boot_event_before_its_status_makes_no_phantom_losses():
    port = Mcu(event_head=1)
    got = []
    with scripted(port, on_event=got.append) as link:
        for s in range(1, 245):                  # the old life got to seq 244: a BOOT seq 0 is 12 "ahead"
            port.event(s, P.EVK_GATE | (P.EVK_BLOCKED if s % 2 else 0), 100 * s)
            port.event_head = s + 1
            if s % 8 == 0:
                link.status()
        link.status()
        assert wait_for(lambda: len([e for e in got if isinstance(e, GateEdge)]) == 244, 5.0)
        port.held.clear()                        # power-on: the new MCU holds only its BOOT event
        port.event(0, P.EVK_BOOT, 0)             # its BOOT, before any status of the new life
        time.sleep(0.2)
        port.uptime, port.event_head = 30, 1
        link.status()
        assert wait_for(lambda: any(isinstance(e, McuReset) for e in got))
        port.event(1, P.EVK_GATE | P.EVK_BLOCKED, 5)
        assert wait_for(lambda: len([e for e in got if isinstance(e, GateEdge)]) == 245)
    assert not [e for e in got if isinstance(e, LostEvent)], [e for e in got if isinstance(e, LostEvent)]


def test_a_restore_that_times_out_is_tried_again_not_dropped():
    port = Mcu()
    with scripted(port, timeout=0.05, retries=2) as link:
        link.set_trigger(7)
        port.silent = True                      # the MCU reset, and does not answer at first
        port.uptime = 5
        port.trigger_n = 0
        port.silent = False
        port.telemetry()                        # its first status shows the reset: a restore is queued
        port.silent = True
        time.sleep(0.4)                         # the restore times out (more than once)
        port.silent = False
        asked = len(port.asked)
        assert wait_for(lambda: (P.CMD_SET_TRIGGER, None) in port.asked[asked:], 3.0), port.asked[asked:]

"""McuLink over a scripted port (no s51): start-up errors, the event sink, gaps asked for again, lost events."""

import struct
import threading
import time

import pytest

from stripeline.edge.link import GateEdge, LinkFault, LostEvent, McuLink, McuTimeout, NoBoardError, WrongFirmwareError
from stripeline.edge.link.events import EventQueue
from stripeline.proto import uart as P

STATUS = struct.Struct("<IIHBBBBHHBBBBBBB")     # the MSG_STATUS payload, as protocol.md lays it out


class ScriptedMcu:
    """A SerialPort that answers like the firmware (hello, status, ACKs, replays of the events it holds);
    `emit` puts an event on the line as the MCU would."""

    def __init__(self, banner="stripeline-c51", event_head=1):
        self.banner = banner
        self.event_head = event_head
        self.held = {}                          # seq -> event frame the MCU can still replay
        self.asked = []                         # (command, seq) of every command received
        self.closed = False
        self._out = bytearray()
        self._lock = threading.Lock()
        self._dec = P.FrameDecoder()

    # ---- SerialPort ----
    @property
    def in_waiting(self):
        with self._lock:
            return len(self._out)

    def read(self, size=1):
        with self._lock:
            data = bytes(self._out[:size])
            del self._out[:size]
        if not data:
            time.sleep(0.002)                   # a real port's read timeout
        return data

    def write(self, data):
        for f in self._dec.feed(data):
            self.asked.append((f.type, f.payload[0] if f.type == P.CMD_REPLAY else None))
            self._answer(f)
        return len(data)

    def flush(self):
        pass

    def close(self):
        self.closed = True

    # ---- the MCU's side ----
    def emit(self, seq, kind, count, line=True):
        frame = P.encode_frame(P.MSG_EVENT, seq, struct.pack("<BIH", kind, count, count & 0xFFFF))
        self.held[seq] = frame
        if line:
            self._send(frame)

    def _send(self, frame):
        with self._lock:
            self._out += frame

    def _answer(self, f):
        if f.type == P.CMD_HELLO:
            self._send(P.encode_frame(P.MSG_HELLO_R, f.seq, struct.pack(
                "<BBBHHBHHBBB", 1, 0, P.PROTO_VERSION, 11059, P.TICK_HZ, P.DEBOUNCE_TICKS, P.HB_TIMEOUT_MS,
                P.SPEED_WINDOW_MS, P.EVENT_SLOTS, P.REJECT_SLOTS, 0) + self.banner.encode()))
        elif f.type == P.CMD_STATUS:
            self._send(P.encode_frame(P.MSG_STATUS, f.seq, STATUS.pack(
                1000, 0, 0, 0x0C, 0, 0, 0, 0, 0, 0, 0, self.event_head, 0, 0, 0, 0)))
        elif f.type == P.CMD_REPLAY:
            if f.payload[0] not in self.held:
                self._send(P.encode_frame(P.MSG_NAK, f.seq, bytes([f.type, P.E_GONE])))
                return
            self._send(self.held[f.payload[0]])
        self._send(P.encode_frame(P.MSG_ACK, f.seq, bytes([f.type])))


def new_link_threads(before):
    return [t.name for t in threading.enumerate() if t not in before and t.name.startswith("mcu-")]


def wait_for(cond, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_a_port_that_cannot_be_opened_names_the_url():
    def refuse(url, baudrate):
        raise OSError("no such device")

    with pytest.raises(NoBoardError, match=r"cannot open '/dev/ttyX9'.*no such device.*dialout"):
        McuLink("/dev/ttyX9", open_port=refuse).open()


def test_garbage_on_the_line_is_wrong_firmware_and_open_leaves_nothing_running():
    class Noise(ScriptedMcu):
        def _answer(self, f):
            self._send(b"\xc0\x13\x37\x42\xc0")   # one frame's worth of bytes with a bad CRC

    port = Noise()
    before = set(threading.enumerate())
    with pytest.raises(WrongFirmwareError, match="no valid stripeline frame"):
        McuLink("fake://noise", timeout=0.05, retries=2, open_port=lambda url, baudrate: port).open()
    assert port.closed and new_link_threads(before) == []


def test_silence_is_a_timeout_not_wrong_firmware():
    class Mute(ScriptedMcu):
        def _answer(self, f):
            pass

    before = set(threading.enumerate())
    with pytest.raises(McuTimeout, match="after 2 tries"):
        McuLink("fake://mute", timeout=0.05, retries=2, open_port=lambda url, baudrate: Mute()).open()
    assert new_link_threads(before) == []


def test_other_firmware_is_refused_by_its_banner():
    port = ScriptedMcu(banner="blinky-1.0")
    with pytest.raises(WrongFirmwareError, match="'blinky-1.0'"):
        McuLink("fake://other", open_port=lambda url, baudrate: port).open()
    assert port.closed


def test_events_go_to_the_sink_in_order_with_a_gap_asked_again():
    port = ScriptedMcu(event_head=1)
    got = []
    with McuLink("fake://mcu", on_event=got.append, open_port=lambda url, baudrate: port) as link:
        port.emit(1, P.EVK_GATE | P.EVK_BLOCKED, 100, line=False)      # lost on the line
        port.emit(2, P.EVK_GATE, 130)
        assert wait_for(lambda: len(got) == 2), (got, port.asked)
        assert (P.CMD_REPLAY, 1) in port.asked
        assert [(e.seq, e.blocked, e.count) for e in got] == [(1, True, 100), (2, False, 130)]
        assert all(isinstance(e, GateEdge) for e in got)
        assert link.events.empty()                # a given sink replaces the link's queue
        assert link.stats["replays"] >= 1 and link.stats["lost"] == 0


def test_an_event_the_mcu_no_longer_has_is_reported_lost_and_the_rest_delivered():
    port = ScriptedMcu(event_head=1)
    got = []
    with McuLink("fake://mcu", on_event=got.append, open_port=lambda url, baudrate: port) as link:
        port.emit(2, P.EVK_GATE | P.EVK_BLOCKED, 200)                  # 1 never existed for the MCU
        assert wait_for(lambda: len(got) == 2), (got, port.asked)
        assert got[0] == LostEvent("event", 1)
        assert isinstance(got[1], GateEdge) and got[1].seq == 2
        assert link.stats["lost"] == 1


def test_a_subscribers_exception_does_not_stop_the_link():
    port = ScriptedMcu(event_head=1)
    seen = []

    def fragile(event):
        seen.append(event)
        raise RuntimeError("subscriber bug")

    with McuLink("fake://mcu", on_event=fragile, open_port=lambda url, baudrate: port) as link:
        port.emit(1, P.EVK_GATE | P.EVK_BLOCKED, 10)
        port.emit(2, P.EVK_GATE, 20)
        assert wait_for(lambda: len(seen) == 2)
        assert link.status().event_head == 1      # the reader still answers commands


def test_the_links_own_queue_keeps_the_newest_counts_the_rest_and_says_so():
    q = EventQueue(maxsize=3)
    for i in range(5):
        q(LostEvent("event", i))
    got = [q.get() for _ in range(4)]
    assert isinstance(got[0], LinkFault) and got[0].key == "overflow"   # its reader learns events are missing
    assert "2 events dropped" in got[0].text
    assert [e.seq for e in got[1:]] == [2, 3, 4]
    assert q.dropped == 2 and q.empty()

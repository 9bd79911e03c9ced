"""McuLink's colour-head side over a scripted port (no s51): CAPTURE events delivered, the distance checked and kept."""

import struct
from pathlib import Path

import pytest

from stripeline.edge.link import CaptureEvent, CaptureMissed, GateEdge, McuLink, McuReset
from stripeline.proto import uart as P

from test_mcu_link import STATUS, ScriptedMcu, wait_for


class CaptureMcu(ScriptedMcu):
    """The scripted MCU, with the uptime it reports settable (a lower one is a reset) and SET_CAPTURE noted."""

    uptime = 1000

    def _answer(self, f):
        if f.type == P.CMD_STATUS:
            self._send(P.encode_frame(P.MSG_STATUS, f.seq, self.status_payload()))
            self._send(P.encode_frame(P.MSG_ACK, f.seq, bytes([f.type])))
            return
        super()._answer(f)

    def status_payload(self):
        return STATUS.pack(self.uptime, 0, 0, 0x0C, 0, 0, 0, 0, 0, 0, 0, self.event_head, 0, 0, 0, 0)

    def distances(self):
        return [struct.unpack("<H", f)[0] for f in self.payloads(P.CMD_SET_CAPTURE)]

    def payloads(self, cmd):
        return [p for t, p in self.raw if t == cmd]

    def write(self, data):
        for f in P.FrameDecoder().feed(data):
            self.raw.append((f.type, f.payload))
        return super().write(data)


def open_link(port):
    port.raw = []
    events = []
    link = McuLink("fake://capture", timeout=0.2, retries=2, auto_heartbeat=False, on_event=events.append,
                   open_port=lambda url, baudrate: port)
    return link.open(), events


def test_capture_events_reach_the_sink_in_order_naming_their_part():
    port = CaptureMcu(event_head=1)
    link, events = open_link(port)
    try:
        link.set_capture_distance(265)
        assert port.distances() == [265] and link.capture_distance == 265
        port.emit(1, P.EVK_GATE | P.EVK_BLOCKED, 1000)
        port.emit(2, P.EVK_GATE, 1160)
        port.emit(3, P.EVK_CAPTURE, 1080 + 265)
        port.emit(4, P.EVK_CAPTURE | P.EVK_CAPTURE_FULL, 1500 + 265)
        port.emit(5, P.EVK_CAPTURE | P.EVK_CAPTURE_LATE, 1700 + 265)
        port.emit(6, P.EVK_CAPTURE | 0x07, 1900 + 265)      # a reason this edge does not know: said, not dropped
        assert wait_for(lambda: len(events) >= 6)
        stats = link.stats
    finally:
        link.close()
    got = [e for e in events if isinstance(e, (GateEdge, CaptureEvent, CaptureMissed))]
    assert [type(e).__name__ for e in got] == ["GateEdge", "GateEdge", "CaptureEvent"] + ["CaptureMissed"] * 3
    cap = got[2]
    assert (cap.count, cap.seq, cap.entry_centre) == (1345, 3, 1080)
    assert [(m.reason, m.count, m.entry_centre) for m in got[3:]] == [
        ("queue full", 1765, 1500), ("late", 1965, 1700), ("reason 7", 2165, 1900)]
    assert stats["captures"] == 1 and stats["captures_missed"] == 3


@pytest.mark.parametrize("bad", [-1, P.CAPTURE_MAX + 1, 2**40, True, 3.0, "265", None])
def test_a_bad_distance_is_refused_before_it_reaches_the_mcu(bad):
    port = CaptureMcu()
    link, _ = open_link(port)
    try:
        with pytest.raises(ValueError, match=r"gate-to-colour-head distance .* 0\.\.32767"):
            link.set_capture_distance(bad)
        assert port.distances() == [] and link.capture_distance == 0
    finally:
        link.close()


def test_the_distance_is_given_again_after_a_reset_and_off_is_kept_off():
    port = CaptureMcu()
    link, events = open_link(port)
    try:
        link.set_capture_distance(300)
        port.uptime = 5                                  # the MCU restarted: its uptime went back
        port.event_head = 1
        port._send(P.encode_frame(P.MSG_STATUS, 0, port.status_payload()))
        assert wait_for(lambda: port.distances() == [300, 300]), port.distances()
        assert any(isinstance(e, McuReset) for e in events)
        link.set_capture_distance(0)
        port.uptime = 900                                # running on ...
        port._send(P.encode_frame(P.MSG_STATUS, 0, port.status_payload()))
        assert wait_for(lambda: link.last_status is not None and link.last_status.uptime_ms == 900)
        port.uptime = 3                                  # ... and restarted again
        port._send(P.encode_frame(P.MSG_STATUS, 0, port.status_payload()))
        assert wait_for(lambda: sum(isinstance(e, McuReset) for e in events) == 2)
        assert wait_for(lambda: len(port.payloads(P.CMD_HELLO)) >= 3)
    finally:
        link.close()
    assert port.distances() == [300, 300, 0]            # off: nothing set again after the second reset


def test_capture_event_vectors_decode_to_their_meaning():
    vectors = Path(__file__).resolve().parents[2] / "proto" / "vectors.txt"
    frames = {f[1]: f for f in (line.split() for line in vectors.read_text().splitlines()) if f and f[0] == "frame"}
    assert P.encode_command(P.CMD_SET_CAPTURE, 0x12, 796).hex() == frames["set_capture"][5]
    want = {"event_capture": (True, None, 70000), "event_capture_full": (True, "queue full", 70500),
            "event_capture_late": (True, "late", 71000)}
    for name, (is_capture, missed, count) in want.items():
        ev = P.decode_message(P.FrameDecoder().feed(bytes.fromhex(frames[name][5]))[0])
        assert (ev.is_capture, ev.capture_missed, ev.count, ev.is_gate, ev.is_fault) == \
            (is_capture, missed, count, False, False), name


@pytest.mark.parametrize("value", ["32768", "-1", "1.5", "near"])
def test_mcu_capture_refuses_a_bad_distance_on_the_command_line(value, capsys):
    from stripeline.proto.cli import main
    with pytest.raises(SystemExit) as done:
        main(["mcu", "-e", "fake://none", "capture", value])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert "distance" in err and "counts" in err, err


def test_mcu_capture_is_a_leaf_of_mcu(capsys):
    from stripeline.proto.cli import main
    with pytest.raises(SystemExit) as done:
        main(["mcu", "capture", "--help"])
    assert done.value.code == 0
    assert "colour head" in capsys.readouterr().out

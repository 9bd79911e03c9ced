"""Protocol codec against proto/ (header constants and vectors), the resequencer, and the plant model's truth."""

import math
import re
from pathlib import Path

import pytest

from stripeline.proto import uart as P
from stripeline.proto.uart import constants
from stripeline.edge.link.sequencing import Resequencer
from stripeline.sim.plant import Part, Plant, Scenario

PROTO = Path(__file__).resolve().parents[2] / "proto"


def header_defines():
    out = {}
    for m in re.finditer(r"^#define\s+(\w+)\s+(0x[0-9A-Fa-f]+|\d+)U?L?\b", (PROTO / "stripeline_proto.h").read_text(),
                         re.M):
        out[m.group(1)] = int(m.group(2), 0)
    return out


def vectors(kind):
    for line in (PROTO / "vectors.txt").read_text().splitlines():
        if line.startswith(kind + " "):
            body, _, meaning = line.partition("#")
            yield body.split()[1:], meaning.strip()


def test_python_constants_match_the_header():
    defs = header_defines()
    shared = [name for name in defs if hasattr(constants, name)]
    assert len(shared) >= 40, shared
    wrong = {n: (defs[n], getattr(constants, n)) for n in shared if defs[n] != getattr(constants, n)}
    assert not wrong, f"stripeline/proto/uart/constants.py disagrees with proto/stripeline_proto.h: {wrong}"


def test_crc_check_value():
    assert P.crc16(b"123456789") == 0x29B1


@pytest.mark.parametrize("fields,meaning", list(vectors("frame")), ids=lambda v: v[0] if isinstance(v, list) else "")
def test_frame_vectors_encode_and_decode(fields, meaning):
    name, t, s, payload, wire = fields
    payload = b"" if payload == "-" else bytes.fromhex(payload)
    assert P.encode_frame(int(t, 16), int(s, 16), payload).hex() == wire, meaning
    frames = P.FrameDecoder().feed(bytes.fromhex(wire))
    assert [(f.type, f.seq, f.payload) for f in frames] == [(int(t, 16), int(s, 16), payload)]


def test_stuffed_vector_really_contains_escapes():
    (fields, _), = [v for v in vectors("frame") if v[0][0] == "reject_stuffed"]
    wire = bytes.fromhex(fields[4])
    assert wire.count(P.SLIP_END) == 2 and P.SLIP_ESC in wire


def test_exchange_vectors_decode_like_the_mcu():
    """The MCU's replies decode into the messages the vector names; bad frames are counted as the MCU counts them."""
    n = 0
    for (name, tx, rx, ce, fe), meaning in vectors("exchange"):
        dec = P.FrameDecoder(max_len=P.MAX_CMD_FRAME)     # the MCU's limit
        good = dec.feed(bytes.fromhex(tx))
        assert (dec.crc_errors, dec.framing_errors) == (int(ce), int(fe)), f"{name}: {meaning}"
        assert len(good) == (0 if rx == "-" else 1), name
        if rx != "-":
            msgs = [P.decode_message(f) for f in P.FrameDecoder().feed(bytes.fromhex(rx))]
            answer = msgs[-1]
            assert isinstance(answer, (P.Ack, P.Nak)) and answer.seq == good[0].seq and \
                answer.command == good[0].type, name
            if name == "hello":
                assert msgs[0].banner == "stripeline-c51" and msgs[0].tick_hz == P.TICK_HZ
            if name == "status":
                st = msgs[0]
                assert (st.uptime_ms, st.count, st.gate_a_clear, st.event_head) == (0, 0, True, 1)
            if name.startswith("reject_"):
                assert isinstance(answer, P.Nak)
        n += 1
    assert n >= 15


def test_decoder_resynchronises_after_garbage_and_loses_nothing_else():
    good = [P.encode_frame(P.MSG_ACK, i, bytes([7])) for i in range(1, 6)]
    stream = good[0] + b"\x13\x37\xdb\x00" + good[1] + good[2][:-3] + good[3] + good[4]
    dec = P.FrameDecoder()
    seqs = [f.seq for f in dec.feed(stream)]
    assert seqs == [1, 2, 4, 5]                     # only the truncated frame 3 is gone
    assert dec.crc_errors + dec.framing_errors == 2


def test_resequencer_delivers_in_order_and_reports_gaps():
    r = Resequencer(256, reach=4, ahead_max=16)
    r.reset(254)
    assert r.push(254, "a") == (["a"], [], [], False)
    ready, missing, skipped, refused = r.push(1, "d")   # 255 and 0 lost, across the wrap
    assert ready == [] and missing == [255, 0] and not skipped and not refused
    assert r.push(0, "c") == ([], [], [], False)
    assert r.push(255, "b") == (["b", "c", "d"], [], [], False)
    assert r.push(255, "b") == ([], [], [], False)       # a late duplicate is dropped (and counted)
    assert r.duplicates == 1
    ready, missing, _, _ = r.push(4, "g")
    assert missing == [2, 3]
    assert r.give_up(2) == ([], True) and r.push(3, "f") == (["f", "g"], [], [], False)
    assert r.push(5 + 17, "far") == ([], [], [], True) and r.refused == 1   # beyond ahead_max: refused
    ready, missing, skipped, _ = r.push(5 + 10, "x")      # a gap longer than the reach: the older part skipped
    assert skipped == [5, 6, 7, 8, 9, 10] and missing == [11, 12, 13, 14] and ready == []


def test_plant_encoder_and_gates_follow_belt_travel():
    sc = Scenario(parts=[Part(40.0, 30.0, "x"), Part(20.0, 25.0, "y")], start_mm=10.0, gate_a_mm=50.0,
                  gate_b_mm=120.0, wobble=0.0, speed_noise=0.0, motor_tau_s=0.01)
    plant = Plant(sc)
    rises = 0
    for _ in range(3000):                           # 3 s at full drive
        rises += sum(1 for _, pin, lv in plant.step(0.001, 1.0) if pin == "enc" and lv == 1)
    assert rises == plant.count == plant.truth_count(plant.x)
    assert plant.count == pytest.approx(plant.x * 500 / (math.pi * 30.0), abs=1)
    edges = [(e.gate, e.blocked, e.part) for e in plant.gate_edges if e.gate == "A"]
    assert edges[:4] == [("A", True, 0), ("A", False, 0), ("A", True, 1), ("A", False, 1)]
    a0 = plant.gate_edges[0]
    # part 0's front (10 mm at t=0) reaches gate A (50 mm) after 40 mm of travel
    assert a0.count == plant.truth_count(40.0)


def test_plant_jam_stops_the_belt():
    plant = Plant(Scenario(jam_at_s=0.5, jam_for_s=10.0))
    for _ in range(1000):
        plant.step(0.001, 1.0)
    c = plant.count
    for _ in range(200):
        plant.step(0.001, 1.0)
    assert c > 0 and plant.count == c

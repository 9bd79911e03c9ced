"""HIL: the colour head's trigger in the real firmware (s51) under the plant, against the plant's truth."""

import pytest

from stripeline.edge.link import CaptureEvent, CaptureMissed, CommandRefused, GateEdge, LostEvent, McuLink, McuReset
from stripeline.proto import uart as P
from stripeline.sim.hil import EmulatedMcu
from stripeline.sim.plant import Part, Scenario

pytestmark = pytest.mark.hil

LENGTHS = [30.0, 45.0, 22.0, 38.0, 26.0, 50.0]
GAPS = [40.0, 40.0, 35.0, 55.0, 30.0, 45.0]


def drain(link):
    out = []
    while not link.events.empty():
        out.append(link.events.get())
    return out


def gate_a_parts(edges):
    """[(blocked count, cleared count)] of gate A, in order, from GateEdge-like records."""
    a = [(e.blocked, e.count) for e in edges if e.gate == "A"]
    assert [b for b, _ in a] == [True, False] * (len(a) // 2), a
    return [(a[i][1], a[i + 1][1]) for i in range(0, len(a), 2)]


def midpoint(blocked, cleared):
    return blocked + (cleared - blocked) // 2          # as the firmware halves it


def run_until(st, cond, limit_s):
    while st.t < limit_s and not cond():
        st.wait_until(st.t + 0.2)


def test_colour_trigger_fires_at_its_scheduled_count_for_every_part():
    parts = [Part(length, gap, i) for i, (length, gap) in enumerate(zip(LENGTHS, GAPS))]
    sc = Scenario(parts=parts, start_mm=20.0, gate_a_mm=60.0, gate_b_mm=160.0, colour_head_mm=110.0, seed=14)
    d = sc.colour_head_counts
    seen = []
    with EmulatedMcu(sc, on_capture=seen.append) as st, McuLink(st.url, timeout=0.5) as link:
        link.set_capture_distance(d)
        assert link.capture_distance == d
        link.motor(True, 255)
        run_until(st, lambda: st.plant.pulses["capture"] >= len(parts), 12.0)
        link.motor(False)
        st.wait_until(st.t + 0.8)
        link.status()
        events = drain(link)
        plant = st.plant
        stats = dict(link.stats)
        snap = st.snapshot()

    assert d == round(50.0 * sc.counts_per_mm) == 265
    truth_parts = gate_a_parts(plant.gate_edges)
    assert len(truth_parts) == len(parts)
    caps = list(plant.captures)
    assert len(caps) == len(parts) and snap["captures"] == len(parts) and seen == caps
    # once per part, in order, each the part the plant had under the head
    assert [c.part for c in caps] == list(range(len(parts)))
    gates = [e for e in events if isinstance(e, GateEdge)]
    link_parts = gate_a_parts(gates)
    got = [e for e in events if isinstance(e, CaptureEvent)]
    assert not [e for e in events if isinstance(e, (CaptureMissed, LostEvent))]
    assert len(got) == len(parts) and stats["captures"] == len(parts) and stats["captures_missed"] == 0
    for i, (cap, ev, (lb, lc), (tb, tc)) in enumerate(zip(caps, got, link_parts, truth_parts)):
        scheduled = midpoint(lb, lc) + d                # the MCU's own gate counts: its schedule
        assert abs(cap.count - scheduled) <= 1, (i, cap.count, scheduled)
        # against the plant's truth: the part's true centre at gate A, plus the distance
        assert abs(cap.count - (midpoint(tb, tc) + d)) <= 1, (i, cap.count, tb, tc)
        # where that centre truly was at the pulse: on the head, within the count's and the head's rounding
        assert abs(cap.offset_mm) <= 1.6 / sc.counts_per_mm, (i, cap.offset_mm)
        # a flash of CAPTURE_PULSE_TICKS ticks (2.78 ms) whatever the main loop is busy with (the ISR entry jitters
        # by tens of us: critical sections), never a tick (0.56 ms) more or less
        assert cap.width_s == pytest.approx(P.CAPTURE_PULSE_TICKS / P.TICK_HZ, abs=1e-4), cap
        # the event says the count it fired at (the plant may see one more before the pin's write lands)
        assert 0 <= cap.count - ev.count <= 1, (i, cap.count, ev.count)
        assert abs(ev.entry_centre - midpoint(lb, lc)) <= 1, (i, ev.entry_centre, lb, lc)
    # each capture reaches the edge after its part cleared gate A (the event stream's order)
    order = [e for e in events if isinstance(e, CaptureEvent) or (isinstance(e, GateEdge) and e.gate == "A"
                                                                  and not e.blocked)]
    assert [type(e).__name__ for e in order] == ["GateEdge", "CaptureEvent"] * len(parts)


def test_missed_captures_are_said_with_their_reason_and_bad_distances_refused():
    # a 45 mm part with the head 4 mm past the gate: its centre passed the head before it cleared the gate (late);
    # then a table full of far rejects: the next part's capture has no slot (queue full)
    parts = [Part(45.0, 0.0, 0), Part(30.0, 120.0, 1)]
    sc = Scenario(parts=parts, start_mm=40.0, gate_a_mm=60.0, gate_b_mm=160.0, colour_head_mm=64.0, seed=15)
    with EmulatedMcu(sc) as st, McuLink(st.url, timeout=0.5) as link:
        with pytest.raises(ValueError, match="0..32767"):
            link.set_capture_distance(P.CAPTURE_MAX + 1)
        for bad in (-1, True, 2.5, "100"):
            with pytest.raises(ValueError, match="gate-to-colour-head distance"):
                link.set_capture_distance(bad)
        # the firmware refuses it itself too (another edge, or a corrupted frame whose CRC matched)
        with pytest.raises(CommandRefused, match="out of range"):
            link.command(P.CMD_SET_CAPTURE, P.CAPTURE_MAX + 1)
        assert link.capture_distance == 0
        d_late = sc.colour_head_counts                  # 21 counts; the part is 239 counts long
        link.set_capture_distance(d_late)
        link.motor(True, 255)
        a_edges = lambda: [e for e in st.plant.gate_edges if e.gate == "A"]
        run_until(st, lambda: len(a_edges()) >= 2, 6.0)     # part 0 cleared gate A
        st.wait_until(st.t + 0.05)
        now = link.status().count
        for i in range(P.REJECT_SLOTS):                 # the shared table full: far ahead, none fires in this run
            link.schedule_reject(now + 30000 + i)
        with pytest.raises(CommandRefused, match="queue full"):
            link.schedule_reject(now + 30100)
        d_full = 300
        link.set_capture_distance(d_full)
        run_until(st, lambda: len(a_edges()) >= 4, 10.0)    # part 1 cleared gate A
        st.wait_until(st.t + 0.6)
        link.motor(False)
        st.wait_until(st.t + 0.6)
        status = link.status()
        events = drain(link)
        plant = st.plant
        stats = dict(link.stats)

    assert len(plant.captures) == 0 and not [e for e in events if isinstance(e, CaptureEvent)]
    missed = [e for e in events if isinstance(e, CaptureMissed)]
    assert [m.reason for m in missed] == ["late", "queue full"] and stats["captures_missed"] == 2
    (b0, c0), (b1, c1) = gate_a_parts([e for e in events if isinstance(e, GateEdge)])
    assert missed[0].count == midpoint(b0, c0) + d_late and missed[0].entry_centre == midpoint(b0, c0)
    assert missed[1].count == midpoint(b1, c1) + d_full and missed[1].entry_centre == midpoint(b1, c1)
    assert status.rejects_pending == P.REJECT_SLOTS and status.rejects_fired == 0


def test_the_distance_is_set_again_after_an_mcu_reset():
    parts = [Part(30.0, 0.0, "before"), Part(30.0, 330.0, "after")]
    sc = Scenario(parts=parts, start_mm=40.0, gate_a_mm=60.0, gate_b_mm=160.0, colour_head_mm=100.0,
                  reset_at_s=(2.0,), seed=16)
    with EmulatedMcu(sc) as st, McuLink(st.url, timeout=0.5) as link:
        link.set_capture_distance(sc.colour_head_counts)
        link.motor(True, 255)
        run_until(st, lambda: st.plant.pulses["capture"] >= 2, 9.0)
        st.wait_until(st.t + 0.3)
        events = drain(link)
        caps = list(st.plant.captures)
    assert st.resets_done == 1 and [e for e in events if isinstance(e, McuReset)]
    assert [c.part for c in caps] == [0, 1], caps        # the part after the reset is caught too
    assert caps[1].t > 2.0 and abs(caps[1].offset_mm) <= 1.6 / sc.counts_per_mm
    assert len([e for e in events if isinstance(e, CaptureEvent)]) == 2


def test_captures_come_through_line_noise():
    # 1 % of the bytes corrupted both ways: each part's five events (gate A twice, the capture, gate B twice)
    # reach the edge once each, repaired where needed; parts 150 mm apart, so the MCU's ring of 4 holds them
    parts = [Part(30.0, 150.0, i) for i in range(5)]
    sc = Scenario(parts=parts, start_mm=10.0, gate_a_mm=40.0, gate_b_mm=110.0, colour_head_mm=75.0,
                  line_noise=0.01, seed=11)
    with EmulatedMcu(sc) as st, McuLink(st.url, timeout=0.5, retries=12) as link:
        link.set_capture_distance(sc.colour_head_counts)
        link.motor(True, 255)
        deadline = st.t + 20.0                        # (simulated s: bounded, whatever the belt does)
        while st.t < deadline and (len(st.plant.gate_edges) < 20 or st.plant.pulses["capture"] < len(parts)):
            st.wait_until(st.t + 0.3)
            if link.faults:                           # a heartbeat lost to the noise stopped the belt
                link.clear_faults()
                link.motor(True, 255)
        link.motor(False)
        st.wait_until(st.t + 1.0)
        link.status()
        events = drain(link)
        caps = list(st.plant.captures)
        corrupted = dict(st.corrupted)
    assert corrupted["to_host"] > 20 and corrupted["to_mcu"] >= 2, corrupted
    assert not [e for e in events if isinstance(e, (LostEvent, CaptureMissed))]
    got = [e for e in events if isinstance(e, CaptureEvent)]
    assert [c.part for c in caps] == list(range(len(parts))) and len(got) == len(parts)
    assert all(0 <= c.count - e.count <= 1 for c, e in zip(caps, got)), [(c.count, e.count) for c, e in zip(caps, got)]

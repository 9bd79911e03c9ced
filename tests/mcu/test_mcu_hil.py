"""Hardware in the loop: the real firmware in s51 under the plant, checked against plant truth through McuLink."""

import time

import pytest

from stripeline.edge.link import CommandRefused, FaultEvent, GateEdge, LostEvent, McuLink, McuReset, TriggerPulse
from stripeline.proto import uart as P
from stripeline.sim.hil import EmulatedMcu
from stripeline.sim.plant import Part, Scenario

pytestmark = pytest.mark.hil

PARTS = [Part(30.0, 40.0, "a"), Part(50.0, 35.0, "b"), Part(25.0, 60.0, "c")]


def drain(link, kind=None):
    out = []
    while not link.events.empty():
        ev = link.events.get()
        if kind is None or isinstance(ev, kind):
            out.append(ev)
    return out


def settle(station, link, seconds=0.4):
    """Stop the belt and let simulated time pass, so every event is out (repairs included)."""
    link.motor(False)
    station.wait_until(station.t + 0.6)          # the belt coasts to a stop
    station.wait_until(station.t + seconds)
    link.status()


def per_gate(edges):
    return {g: [(e.blocked, e.count) for e in edges if e.gate == g] for g in "AB"}


def assert_same_edges(got, truth):
    """Each gate's edges, in order, each once, counts within +-1 (edges of the two gates may
    interleave differently when they are a debounce time apart)."""
    g, t = per_gate(got), per_gate(truth)
    for gate in "AB":
        assert [b for b, _ in g[gate]] == [b for b, _ in t[gate]], gate
        for (b, cg), (_, ct) in zip(g[gate], t[gate]):
            assert abs(cg - ct) <= 1, (gate, cg, ct)


def test_run_against_plant_truth():
    sc = Scenario(parts=PARTS, start_mm=15.0, gate_a_mm=60.0, gate_b_mm=140.0, seed=3)
    n = 25
    with EmulatedMcu(sc) as st, McuLink(st.url, timeout=0.5) as link:
        link.set_trigger(n)
        link.motor(True, 255)
        st.wait_until(1.6)                            # soft start done, belt near full speed
        now = link.status().count
        targets = [now + 2000, now + 2150, now + 2240, now + 2400]
        for c in reversed(targets):                   # out of order: the MCU keeps them sorted
            link.schedule_reject(c)
        with pytest.raises(CommandRefused, match="queue full"):
            link.schedule_reject(now + 2600)          # a fifth pending one is refused (queue of 4)
        speeds = []
        for _ in range(4):
            st.wait_until(st.t + 0.3)
            s = link.status()
            boundary = (s.uptime_ms // P.SPEED_WINDOW_MS) * P.SPEED_WINDOW_MS / 1000.0
            w = P.SPEED_WINDOW_MS / 1000.0
            window = lambda end: (st.plant.x_back_at(end) - st.plant.x_back_at(end - w)) * st.plant.cpm / w
            # the MCU's main loop takes up a window's speed just after the window closes: a status built in
            # between still reports the window before (both are the belt's true travel over a fixed window)
            speeds.append((s.speed_cps, window(boundary), window(boundary - w)))
        st.wait_until(5.4)
        settle(st, link)
        events = drain(link)
        plant = st.plant

    # speed over the fixed window, against the belt's true travel: within 2 %
    for measured, truth, truth_before in speeds:
        assert truth > 500
        assert measured == pytest.approx(truth, rel=0.02) or measured == pytest.approx(truth_before, rel=0.02), \
            (measured, truth, truth_before)

    # every gate edge once, in order, with its count within +-1
    gates = [e for e in events if isinstance(e, GateEdge)]
    assert len(plant.gate_edges) == 12               # 3 parts x 2 gates x (blocked, clear)
    assert_same_edges(gates, plant.gate_edges)

    # triggers: exactly every n counts, each reported with the count the plant saw (+1 at most)
    trig = [e for e in events if isinstance(e, TriggerPulse)]
    assert len(trig) == len(plant.triggers) > 30
    assert [t.count for t in trig] == [n * (i + 1) for i in range(len(trig))]
    for t, p in zip(trig, plant.triggers):
        assert 0 <= p.count - t.count <= 1, (t, p)

    # rejects: each fired once, within +-1 count of its schedule
    assert len(plant.rejects) == 4
    for want, got in zip(sorted(targets), plant.rejects):
        assert abs(got.count - want) <= 1, (want, got)


def test_heartbeat_loss_stops_the_motor_within_500_ms():
    with EmulatedMcu(Scenario(seed=5)) as st, McuLink(st.url, timeout=0.5) as link:
        link.motor(True, 255)
        st.wait_until(1.0)
        link.auto_heartbeat = False                   # the edge falls silent
        time.sleep(0.15)                              # let an in-flight heartbeat finish
        sent = st.bytes_moved["to_mcu"]
        t_last = st.t                                 # no byte reaches the MCU after this
        st.wait_until(t_last + 1.0)
        assert st.bytes_moved["to_mcu"] == sent
        off = [t for t, drive, enabled in st.drive_log if t > t_last and not enabled]
        assert off, "motor never switched off"
        assert off[0] - t_last <= 0.5
        link.auto_heartbeat = True
        st.wait_until(st.t + 0.2)
        assert link.status().faults == 1 << (P.FAULT_HEARTBEAT - 1)
        faults = drain(link, FaultEvent)
        assert [f.code for f in faults] == [P.FAULT_HEARTBEAT]
        with pytest.raises(Exception, match="fault is latched"):
            link.motor(True, 255)
        link.clear_faults()
        link.motor(True, 255)                         # accepted again once cleared


def test_jam_stops_the_motor_and_reports_the_fault():
    with EmulatedMcu(Scenario(jam_at_s=1.8, jam_for_s=30.0, seed=6)) as st, McuLink(st.url, timeout=0.5) as link:
        link.motor(True, 255)
        st.wait_until(3.0)
        s = link.status()
        st.wait_until(3.3)
        link.status()
        faults = drain(link, FaultEvent)
    assert [f.code for f in faults] == [P.FAULT_JAM]
    assert not s.motor_on and s.faults == 1 << (P.FAULT_JAM - 1)
    off = [t for t, drive, enabled in st.drive_log if t > 1.8 and not enabled]
    assert off and off[0] - 1.8 <= 0.8                # two 256 ms windows without a count at most


def test_line_noise_loses_no_gate_event_and_no_command():
    # parts 150 mm apart: at most four gate events in ~0.9 s, the MCU's ring (EVENT_SLOTS), so
    # a lost event is asked again before it is overwritten
    parts = [Part(30.0, 150.0, i) for i in range(5)]
    sc = Scenario(parts=parts, start_mm=10.0, gate_a_mm=40.0, gate_b_mm=110.0, line_noise=0.01, seed=11)
    with EmulatedMcu(sc) as st, McuLink(st.url, timeout=0.5, retries=12) as link:
        link.set_trigger(40)
        for i in range(10):                           # a stream of commands under noise: each lands once
            link.set_trigger(40 + i)
            assert link.status().trigger_n == 40 + i
        link.motor(True, 255)
        st.wait_until(st.t + 1.2)
        now = link.status().count
        # far enough ahead that retries under noise (wall-clock timeouts, while the sim runs faster than real
        # time) still land before the belt gets there
        targets = [now + 6000 + 150 * i for i in range(4)]
        for i, c in enumerate(targets):
            link.schedule_reject(c)
            assert link.status().rejects_pending == i + 1, "a reject command was lost or doubled"
        deadline = st.t + 20.0                        # (simulated s: bounded, whatever the belt does)
        while st.t < deadline and (len(st.plant.gate_edges) < 20 or link.status().count < targets[-1] + 20):
            st.wait_until(st.t + 0.3)
            if link.faults:
                # a heartbeat lost to the noise (the sim runs faster than the wall clock the heartbeat
                # keeps) stopped the belt: restarted, as the daemon's auto-recover does
                link.clear_faults()
                link.motor(True, 255)
        settle(st, link, 0.6)
        events = drain(link)
        gates = [e for e in events if isinstance(e, GateEdge)]
        plant = st.plant
        corrupted = dict(st.corrupted)
        stats = dict(link.stats)
    lost = [e for e in events if isinstance(e, LostEvent)]
    assert corrupted["to_mcu"] >= 2 and corrupted["to_host"] > 20, corrupted
    assert len(plant.gate_edges) == 20
    assert not lost, (lost, stats)
    assert_same_edges(gates, plant.gate_edges)
    assert stats["replays"] + stats["retries"] > 0, stats   # the noise did bite, and was repaired
    assert len(plant.rejects) == 4                    # every reject command arrived, and only once
    assert all(abs(r.count - c) <= 1 for r, c in zip(plant.rejects, targets))


def test_mcu_reset_is_detected_and_recovered():
    parts = [Part(30.0, 200.0, "before"), Part(30.0, 400.0, "after")]
    sc = Scenario(parts=parts, start_mm=10.0, gate_a_mm=40.0, gate_b_mm=100.0, reset_at_s=(2.2,), seed=8)
    with EmulatedMcu(sc) as st, McuLink(st.url, timeout=0.5) as link:
        link.set_trigger(30)
        link.motor(True, 255)
        st.wait_until(6.5)
        s = link.status()
        settle(st, link, 0.3)
        events = drain(link)
        plant = st.plant
    resets = [e for e in events if isinstance(e, McuReset)]
    assert st.resets_done == 1 and len(resets) == 1
    assert s.motor_on and s.trigger_n == 30            # settings restored on the new MCU
    gates = [e for e in events if isinstance(e, GateEdge)]
    got, truth = per_gate(gates), per_gate(plant.gate_edges)
    assert {g: [b for b, _ in v] for g, v in got.items()} == {g: [b for b, _ in v] for g, v in truth.items()}
    # counts stay continuous through the reset: after it, the link's count is the MCU's plus the
    # count at the reset, so they track the plant with the belt travel lost during the reboot
    after = [(g, e) for gate in "AB" for g, e in zip([x for x in gates if x.gate == gate],
                                                      [x for x in plant.gate_edges if x.gate == gate]) if e.t > 2.3]
    assert len(after) == 4
    offsets = {e.count - g.count for g, e in after}
    assert max(offsets) - min(offsets) <= 1 and 0 <= min(offsets) < 200
    trig = [e for e in events if isinstance(e, TriggerPulse)]
    assert trig[-1].count > s.count + link.count_offset - 31   # triggering resumed after the reset


def test_same_scenario_gives_the_same_trace_twice():
    script = [(0.02, P.encode_command(P.CMD_SET_TRIGGER, 1, 10)),
              (0.03, P.encode_command(P.CMD_MOTOR, 2, True, 255))]
    script += [(0.1 + 0.1 * i, P.encode_command(P.CMD_HEARTBEAT, 3 + i)) for i in range(14)]
    sc = Scenario(parts=[Part(10.0, 10.0, "x")], start_mm=5.0, gate_a_mm=20.0, seed=21)
    hashes, counts = [], []
    for _ in range(2):
        with EmulatedMcu(sc, host_script=script, duration_s=1.5) as st:
            st.wait_until(1.5)
            hashes.append(st.trace_hash)
            counts.append((st.plant.count, len(st.plant.triggers), bytes(st.uart_to_host)))
    assert counts[0][0] > 100 and counts[0][1] > 10
    assert hashes[0] == hashes[1]
    assert counts[0] == counts[1]


def test_s51_runs_in_the_stations_session_but_not_its_process_group():
    """s51 stays in the caller's session (a session is its own scheduling group, autogroup: one of its own took an
    equal share of the CPU with the whole station's, whatever the daemon's nice values), in a process group of its
    own (a Ctrl-C on the terminal reaches the station, which closes s51 itself)."""
    import os

    with EmulatedMcu(Scenario(parts=[])) as st:
        pid = st._s51.proc.pid
        assert os.getsid(pid) == os.getsid(0)
        assert os.getpgid(pid) == pid != os.getpgid(0)

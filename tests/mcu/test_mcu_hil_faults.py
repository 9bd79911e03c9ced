"""Issue 12's link items on the emulated MCU (real firmware in s51): a killed MCU is a fault and stops the
station taking parts, a paused one clears again, and a restarted daemon learns what it missed."""

import re
import sys
import time
from pathlib import Path

import pytest

from stripeline.edge.daemon.config import StationConfig
from stripeline.edge.daemon.faults import Faults
from stripeline.edge.daemon.health import Counters
from stripeline.edge.daemon.link_adapter import SILENT_FAULT, McuAdapter
from stripeline.sim.hil import EmulatedMcu
from stripeline.sim.plant import Part, Scenario

sys.path.insert(0, str(Path(__file__).parent))
from test_mcu_link import wait_for  # noqa: E402

pytestmark = pytest.mark.hil


class Daemon:
    """The daemon's side of McuEvents, recording what the link hands it."""

    def __init__(self):
        self.running = True
        self.counters = Counters()
        self.faults = Faults()
        self.gates = []
        self.triggers = []

    def on_trigger(self, number, encoder):
        self.triggers.append(encoder)

    def on_gate(self, blocked, count):
        self.gates.append((blocked, count))

    def on_count(self, t_us, count):
        pass

    def on_fault(self, text):
        self.faults.add(text)

    def on_fault_cleared(self, text):
        self.faults.resolve(text)

    def healthy(self):
        return True


def config(url, **kw):
    return StationConfig(station="hil", mcu_url=url, camera={}, calibration=None, recipe=None,
                         store=Path("/nonexistent"), token="t" * 32, **kw)


def test_a_killed_mcu_is_a_fault_the_station_takes_no_parts_and_it_clears_when_the_mcu_returns():
    with EmulatedMcu(Scenario(seed=31)) as st:
        ad = McuAdapter.open(st.url, config(st.url, duty=255))
        try:
            d = Daemon()
            ad.attach(d)
            st.wait_until(1.0)
            info = ad.info()
            assert info["taking_parts"] and info["motor_on"] and not info["silent"]
            st.kill_mcu()                              # kill -9 of s51
            assert wait_for(lambda: not ad.info()["taking_parts"], 5.0)
            info = ad.info()
            assert info["silent"] and info["motor_on"] is None and info["quiet_s"] >= 1.0
            assert SILENT_FAULT in list(d.faults)
            st.revive_mcu()                            # powered on again: a fresh MCU
            assert wait_for(lambda: ad.info()["taking_parts"], 5.0)
            assert SILENT_FAULT not in list(d.faults) and d.faults.cleared == 1
            assert wait_for(lambda: any("MCU reset detected" in f for f in d.faults), 5.0)   # its first status
            assert wait_for(lambda: (ad.link.last_status or info).motor_on, 5.0)   # the belt runs again
        finally:
            ad.close()


def test_a_restarted_daemon_takes_or_names_every_part_that_entered_while_it_was_away():
    # gate A 500 counts before the (virtual) laser; parts 20 mm long, 40 mm apart: one or two between the gate
    # and the laser at any time
    sc = Scenario(parts=[Part(20.0, 40.0, i) for i in range(12)], start_mm=30.0, gate_a_mm=40.0,
                  gate_b_mm=2000.0, seed=33)
    g2l = int(round(95.0 * sc.counts_per_mm))
    # paced to the wall clock: the host's heartbeats, commands and frames run by it. Unpaced, an idle machine
    # ran the plant several times faster than real time and the host fell behind it: fewer parts and frames
    # in the test's span than it counts on (CI on a quiet machine)
    with EmulatedMcu(sc, realtime=True) as st:
        cfg = config(st.url, duty=160, trigger_interval=8, gate_to_laser=g2l, heartbeat_s=0.1)
        ad1 = McuAdapter.open(st.url, cfg)
        d1 = Daemon()
        ad1.attach(d1)
        st.wait_until(2.2)
        # the daemon is killed: its threads stop, no heartbeat, no motor-off; the MCU stops the belt itself
        ad1._stop.set()
        ad1.link.close()
        st.wait_until(st.t + 1.5)
        ad2 = McuAdapter.open(st.url, cfg)
        try:
            d2 = Daemon()
            ad2.attach(d2)
            st.wait_until(st.t + 5.0)
            ad2.link.status()
            truth = [e.count for e in st.plant.gate_edges if e.gate == "A" and e.blocked]
            clears = [e.count for e in st.plant.gate_edges if e.gate == "A" and not e.blocked]
        finally:
            ad2.close()
    assert len(truth) >= 8
    d1_last = max(d1.triggers)                      # what daemon 1 saw frames of
    d2_first = min(d2.triggers)
    start_faults = [f for f in d2.faults if "started on a running MCU" in f]
    assert len(start_faults) == 1, list(d2.faults)
    text = start_faults[0]
    named = [int(c) for c in re.findall(r"\d+", (re.search(r"entries at counts \[([\d, ]*)\] had reached", text) or
                                                   re.search(r"()", text)).group(1))]
    unknown = re.search(r"entries between counts (\d+) and (\d+) are unknown", text)
    lo, hi = map(int, unknown.groups()) if unknown else (0, -1)
    seen2 = [c for b, c in d2.gates if b]
    unaccounted = []
    for a, b in zip(truth, clears):
        measured_by_1 = b + g2l <= d1_last and any(abs(c - a) <= 1 for bl, c in d1.gates if bl)
        measured_by_2 = any(abs(c - a) <= 1 for c in seen2) and a + g2l >= d2_first
        if a + g2l > d1_last and not measured_by_2 and not any(abs(c - a) <= 1 for c in named) \
                and not lo <= a <= hi and a < d2_first:
            unaccounted.append(a)
        elif not (measured_by_1 or measured_by_2) and a >= d2_first:
            unaccounted.append(a)
    assert not unaccounted, (unaccounted, truth, d1_last, d2_first, text, d2.gates)
    # the part(s) in flight at the kill: taken from the MCU's history, or named as missed
    in_flight = [a for a, b in zip(truth, clears) if a < d2_first and b + g2l > d1_last]
    assert in_flight
    assert all(any(abs(c - a) <= 1 for c in seen2 + named) or lo <= a <= hi for a in in_flight)


WRAP_FIRMWARE = Path(__file__).resolve().parents[2] / "mcu" / "build" / "wrap" / "conveyor.ihx"
WRAP_START = 0xFFFFF000                            # count and uptime at power-on in that build (mcu/Makefile)


@pytest.fixture(scope="module")
def wrap_firmware():
    import subprocess
    subprocess.run(["make", "-s", "-C", str(WRAP_FIRMWARE.parents[2]), "wrap"], check=True,
                   stdout=subprocess.DEVNULL)
    return WRAP_FIRMWARE


def test_the_firmwares_uptime_and_encoder_wraps_are_wraps_on_the_edge(wrap_firmware):
    from stripeline.edge.link import GateEdge, McuLink, McuReset, TriggerPulse
    parts = [Part(30.0, 60.0, i) for i in range(8)]
    sc = Scenario(parts=parts, start_mm=10.0, gate_a_mm=60.0, gate_b_mm=140.0, seed=34)
    n = 25
    with EmulatedMcu(sc, firmware=wrap_firmware) as st, McuLink(st.url, timeout=0.5) as link:
        got = []
        assert link.start_status.uptime_ms >= WRAP_START and link.start_status.count == WRAP_START
        link.set_trigger(n)
        link.motor(True, 255)
        st.wait_until(6.5)                          # 4.1 s to the uptime wrap, ~4 s to the count's
        link.motor(False)
        st.wait_until(st.t + 0.8)
        s = link.status()
        while not link.events.empty():
            got.append(link.events.get())
        stats = link.stats
        plant = st.plant
    assert s.uptime_ms < 5000 and s.count < 3000    # both wrapped on the MCU
    assert stats["resets"] == 0 and not [e for e in got if isinstance(e, McuReset)]
    assert stats["uptime_wraps"] == 1 and stats["count_wraps"] == 1
    trig = [e for e in got if isinstance(e, TriggerPulse)]
    assert len(trig) == len(plant.triggers) > 100
    assert [t.count for t in trig] == [WRAP_START + n * (i + 1) for i in range(len(trig))]   # straight on
    assert trig[-1].count > 1 << 32
    edges = [e for e in got if isinstance(e, GateEdge)]
    truth = plant.gate_edges
    assert len(edges) == len(truth) >= 8
    for g in "AB":
        mine = [e for e in edges if e.gate == g]
        want = [e for e in truth if e.gate == g]
        assert [e.blocked for e in mine] == [e.blocked for e in want]
        assert all(abs(e.count - (WRAP_START + w.count)) <= 1 for e, w in zip(mine, want))

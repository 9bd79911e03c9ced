"""Frames of a hardware-triggered camera keep their true encoder counts through an MCU power-cycle (issue 12):
the camera counts every plant pulse, the link only the ones whose reports reached it; the pairer re-syncs."""

import re
import sys
import threading
import time
from pathlib import Path

import pytest

from stripeline.edge.daemon.link_adapter import McuAdapter
from stripeline.edge.daemon.pairing import TriggerPairer
from stripeline.sim.hil import EmulatedMcu
from stripeline.sim.plant import Part, Scenario

sys.path.insert(0, str(Path(__file__).parent))
from test_mcu_hil_faults import Daemon, config  # noqa: E402
from test_mcu_link import wait_for  # noqa: E402

pytestmark = pytest.mark.hil


class PairingDaemon(Daemon):
    """The daemon's side with the real pairer behind it (core.EdgeDaemon wires the same two calls)."""

    def __init__(self):
        super().__init__()
        self.pairer = TriggerPairer()

    def on_trigger(self, number, encoder):
        super().on_trigger(number, encoder)
        self.pairer.add_trigger(number, encoder)

    def on_mcu_reset(self):
        self.reported_before_reset = len(self.triggers)
        self.reset_us = time.monotonic_ns() // 1000
        self.pairer.resync(self.reset_us)


def test_frames_pair_with_their_true_counts_after_the_mcu_is_power_cycled():
    frames = []                                      # the camera: (index, t_us, plant's true count)
    lock = threading.Lock()
    kill_at_next_pulse = threading.Event()
    station = []

    def expose(index, count, belt_mm):
        with lock:
            frames.append((index, time.monotonic_ns() // 1000, count))
        if kill_at_next_pulse.is_set():
            # the MCU dies a quantum (1 ms) after this pulse, its report (several bytes on the UART) unsent: at
            # least one pulse of the old life is never reported, whatever the machine's load (killed at a random
            # instant, an idle machine had every report through and the check below had nothing to look at)
            kill_at_next_pulse.clear()          # once: the new life runs on
            station[0].kill_mcu()

    sc = Scenario(parts=[Part(20.0, 40.0, i) for i in range(6)], start_mm=30.0, seed=41)
    # paced to the wall clock: the host's heartbeats, commands and frames run by it. Unpaced, an idle machine
    # ran the plant several times faster than real time and the host fell behind it: fewer parts and frames
    # in the test's span than it counts on (CI on a quiet machine)
    with EmulatedMcu(sc, on_trigger=expose, realtime=True) as st:
        station.append(st)
        ad = McuAdapter.open(st.url, config(st.url, duty=255, trigger_interval=6))
        try:
            d = PairingDaemon()
            ad.attach(d)
            st.wait_until(1.2)
            # processing asks as frames come: the first frame fixes the offset (here, the old life's)
            assert wait_for(lambda: d.pairer.encoder_for(frames[0][0], frames[0][1]) is not None, 5.0)
            kill_at_next_pulse.set()
            assert wait_for(lambda: not st.mcu_alive, 5.0)
            st.wait_until(st.t + 0.6)                # the belt coasts; nothing is triggered
            st.wait_until(st.t + 0.6)
            stopped_at = st.plant.count              # the coasting belt has stopped: the new life counts from here
            st.revive_mcu()
            assert wait_for(lambda: d.pairer.resyncs == 1, 5.0)
            st.wait_until(st.t + 1.5)
            with lock:
                taken = list(frames)                 # the frames judged; the link's reports of them to come
            n_after = sum(1 for _, t, _ in taken if t >= d.reset_us)
            assert wait_for(lambda: len(d.triggers) - d.reported_before_reset >= n_after, 5.0)
        finally:
            ad.close()
    before = [f for f in taken if f[1] < d.reset_us]
    after = [f for f in taken if f[1] >= d.reset_us]
    assert len(before) > 50 and len(after) > 50
    lost = len(before) - d.reported_before_reset   # the old life's pulses whose reports died with it
    paired = {i: d.pairer.encoder_for(i, t) for i, t, _ in taken}    # in exposure order, as processing asks
    # before the kill: counts are the plant's own (one life, no offset)
    old = [(paired[i], c) for i, _, c in before if paired[i] is not None]
    assert len(old) == d.reported_before_reset > 50 and all(p == c for p, c in old)
    # after it: the edge's counts run on from the old life's last one, a constant step from the plant's (which
    # went on counting while the belt coasted): every new frame paired, each with its own pulse's count
    new = [(paired[i], c) for i, _, c in after]
    # the new MCU counts from 0 at power-on; the link carries its counts on from `count_offset` (said in the fault)
    offset = int(re.search(r"counts continue from (\d+)", " ".join(d.faults)).group(1))
    wrong = [(p, offset + c - stopped_at) for p, c in new if p != offset + c - stopped_at]
    assert not wrong, (len(wrong), wrong[:5])
    assert lost > 0          # the killing pulse's report, at least, died with the MCU
    # and the old life's unreported pulses are left unpaired, not given the new life's counts
    assert all(paired[i] is None for i, _, _ in before[len(before) - lost:])

"""Frame/encoder pairing and the gate-to-laser part windows."""

import numpy as np

from stripeline.edge.daemon.pairing import CountInterpolator, TriggerPairer
from stripeline.edge.daemon.tracker import PartTracker


def test_trigger_pairer_uses_the_mcu_count_and_counts_gaps():
    p = TriggerPairer()
    for n in range(10, 15):
        p.add_trigger(n, 1000 + 4 * n)
    p.add_trigger(18, 1000 + 4 * 18)     # 15, 16, 17 never reported
    assert p.trigger_gaps == 3
    # the camera numbers its frames from 0; the first frame is trigger 10's exposure
    assert p.encoder_for(0) == 1040
    assert p.encoder_for(4) == 1056
    # trigger 16's report was lost; the triggers either side are evenly spaced (the MCU fires every 4 counts),
    # so its count is on that line: inferred and counted
    assert p.encoder_for(6) == 1064 and p.triggers_inferred == 1
    assert p.encoder_for(8) == 1072


def test_a_lost_trigger_is_inferred_only_across_an_even_closed_gap():
    p = TriggerPairer()
    for n in range(0, 5):
        p.add_trigger(n, 500 + 6 * n)
    assert p.encoder_for(0) == 500
    assert p.encoder_for(6) is None            # trigger 6 lost and nothing reported after it yet: wait
    p.add_trigger(9, 500 + 6 * 9 + 1)         # a tick's lag: still even within a count
    # on the line within the one count a tick may lag
    assert abs(p.encoder_for(6) - (500 + 6 * 6)) <= 1 and abs(p.encoder_for(7) - (500 + 6 * 7)) <= 1
    p.add_trigger(10, 560)                    # the interval changed (or the belt stopped) ...
    p.add_trigger(14, 600)
    p.add_trigger(15, 630)                    # ... so a gap whose spacing disagrees with the one before it
    assert p.encoder_for(12) is None          # is not bridged: unpaired, not guessed
    q = TriggerPairer()
    q.add_trigger(0, 0)
    q.add_trigger(1, 4)
    q.add_trigger(1 + TriggerPairer.MAX_INFERRED_GAP + 5, 4 * (1 + TriggerPairer.MAX_INFERRED_GAP + 5))
    assert q.encoder_for(0) == 0 and q.encoder_for(30) is None   # too long a gap to infer
    assert p.triggers_inferred == 2 and q.triggers_inferred == 0


def test_trigger_pairer_resyncs_after_an_mcu_reset_that_lost_its_last_pulses():
    # the old MCU fires 10 pulses; the camera exposes all 10 (frames 0..9 at t = 0..9 ms) but the reports of
    # the last 3 die with it: the link numbers triggers 1..7. After the reset (told at t = 50 ms) the new MCU's
    # pulses are link triggers 8.. while the camera goes on at frame 10..
    p = TriggerPairer()
    for n in range(1, 8):
        p.add_trigger(n, 100 * n)
    assert p.encoder_for(0, 0) == 100 and p.encoder_for(6, 6_000) == 700
    p.resync(50_000)
    assert p.encoder_for(8, 8_000) is None              # an old-life frame whose report died: unpaired
    assert p.encoder_for(10, 60_000) is None            # the new life has reported nothing yet: wait
    for n in range(8, 13):
        p.add_trigger(n, 5000 + 100 * n)
    # frame 10 is the new life's first pulse, trigger 8 (the old offset would say trigger 11)
    assert [p.encoder_for(f, 60_000 + f) for f in range(10, 15)] == [5800, 5900, 6000, 6100, 6200]
    assert p.encoder_for(5, 5_000) == 600               # an old-life frame still waiting keeps its pairing
    assert p.encoder_for(7, 7_000) is None
    assert p.trigger_gaps == 0 and p.resyncs == 1
    # a second reset, this time losing nothing: pairing goes on with the same numbers
    p.resync(100_000)
    p.add_trigger(13, 9000)
    assert p.encoder_for(15, 110_000) == 9000


def test_mcu_reset_reaches_the_pairer_through_the_link_adapter():
    from stripeline.edge.daemon.link_adapter import DaemonEvents
    from stripeline.edge.link import McuReset

    class Daemon:
        def __init__(self):
            self.faults, self.resets = [], 0

        def on_fault(self, text):
            self.faults.append(text)

        def on_mcu_reset(self):
            self.resets += 1

    d = Daemon()
    DaemonEvents()._deliver(McuReset(count_offset=123, uptime_before_ms=9000), d)
    assert d.resets == 1 and "reset" in d.faults[0]


def test_count_interpolator_follows_a_speed_change():
    ci = CountInterpolator(max_extrapolate_us=20_000)
    # 1 count/ms for 100 ms, then 3 counts/ms
    for t_ms in range(0, 101, 10):
        ci.add_sample(t_ms * 1000, t_ms)
    for t_ms in range(110, 201, 10):
        ci.add_sample(t_ms * 1000, 100 + 3 * (t_ms - 100))
    assert ci.count_at(55_000) == 55
    assert ci.count_at(150_000) == 250
    np.testing.assert_array_equal(ci.count_at(np.array([5_000, 105_000])), [5, 115])
    assert ci.count_at(210_000) == 430          # extrapolated at the last speed
    assert ci.count_at(230_000) is None          # too far past the newest sample: wait, do not guess


def test_tracker_places_windows_at_the_laser_and_drops_flicker():
    t = PartTracker(gate_to_laser=500, padding=10, min_counts=5)
    assert t.on_gate(True, 100) is None
    w = t.on_gate(False, 180)
    assert (w.start, w.end, w.centre) == (590, 690, 640)
    t.on_gate(True, 300)
    assert t.on_gate(False, 302) is None and t.rejected_short == 1
    t.on_gate(True, 400)
    t.on_gate(False, 450)
    assert [(x.gate_in, x.start, x.end) for x in t.waiting] == [(100, 590, 690), (400, 890, 960)]
    t.take(w)
    assert [x.gate_in for x in t.waiting] == [400]
    assert t.on_gate(False, 999) is None and t.unpaired_edges == 1


def test_a_late_trigger_report_is_estimated_on_the_mcus_schedule():
    # the line's repairs hold the MCU's reports back in order: frames 10.. have no report yet
    p = TriggerPairer()
    for n in range(0, 10):
        p.add_trigger(n, 4000 + 6 * n)
    assert p.encoder_for(0) == 4000
    assert p.encoder_for(13) is None                       # not reported: waits
    assert p.estimate_for(13) == 4000 + 6 * 13 and p.triggers_estimated == 1
    assert p.estimate_for(5) == 4030 and p.triggers_estimated == 1   # a reported one is its report
    assert p.estimate_for(9 + TriggerPairer.MAX_ESTIMATE_AHEAD + 1) is None   # too far past the newest report
    q = TriggerPairer()
    for n, c in ((0, 0), (1, 6), (2, 20)):                 # uneven: the interval changed (or the belt stopped)
        q.add_trigger(n, c)
    assert q.encoder_for(0) == 0 and q.estimate_for(4) is None and q.triggers_estimated == 0


def test_no_estimate_across_an_mcu_reset():
    p = TriggerPairer()
    for n in range(0, 6):
        p.add_trigger(n, 100 + 6 * n)
    assert p.encoder_for(0, t_us=0) == 100
    p.resync(t_us=1000)
    p.add_trigger(6, 900)                                  # the new life's first pulse (the link numbers on)
    assert p.encoder_for(20, t_us=2000) == 900             # frame 20 is the new life's first trigger
    # frame 23 = trigger 9: not reported, and the new life has no spacing of its own yet (the old life's
    # would put it on the old schedule)
    assert p.estimate_for(23, t_us=2100) is None
    p.add_trigger(7, 906)
    p.add_trigger(8, 912)
    assert p.estimate_for(23, t_us=2100) == 918
    # an old-life frame past the old life's last report stays unpaired (its report died with the MCU)
    assert p.estimate_for(8, t_us=500) is None


def test_frame_counts_estimate_only_a_frame_that_waited():
    import time

    from stripeline.edge.camera.base import Frame
    from stripeline.edge.daemon.pairing import FrameCounts

    fc = FrameCounts(hardware_triggered=True)
    for n in range(0, 10):
        fc.triggers.add_trigger(n, 6 * n)
    now = time.monotonic_ns() // 1000
    img = np.zeros((2, 2), np.uint8)
    assert fc.count_of(Frame(img, now, 0, received_us=now)) == 0
    assert fc.count_of(Frame(img, now, 12, received_us=now)) is None          # just taken: wait for its report
    old = now - FrameCounts.ESTIMATE_AFTER_US - 1000
    assert fc.count_of(Frame(img, old, 12, received_us=old)) == 72

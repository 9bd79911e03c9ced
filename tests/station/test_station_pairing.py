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
    assert p.encoder_for(6) is None      # trigger 16 was lost: unpaired, not guessed
    assert p.encoder_for(8) == 1072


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

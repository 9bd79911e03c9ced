"""A trigger report the line damaged holds no later one back: each is delivered (and paired) as it comes.

Under line noise on a starved CPU (issue 12's soak at load 7-9: 2 CPU hogs beside the station) the link's
repairs fell behind the damaged reports; with the trigger stream delivered in order, every report behind an
unrepaired one waited, frames waited past their pairing time and were dropped (3639 of 7800 in a 5-minute
run), gaps in the map merged neighbouring parts or hid them: parts lost, doubled, rejects missed. These tests
replay what that run showed, deterministically: reports lost and their repairs coming seconds later, after
newer ones."""

import collections

from stripeline.edge.daemon.pairing import TriggerPairer
from stripeline.edge.link.counts import CountClock
from stripeline.edge.link.events import LostEvent, TriggerPulse
from stripeline.edge.link.jobs import RepairQueue
from stripeline.edge.link.sequencing import EventStream, Resequencer
from stripeline.proto import uart as P


def _stream():
    got = []
    repairs = RepairQueue()
    stream = EventStream(CountClock(), repairs, got.append)
    stream.start(0)
    stream.restart_triggers()
    stream.triggers_restarted()
    return stream, repairs, got


def _trigger(k, interval=7):
    return P.Trigger(k & 0xFF, k & 0xFFFF, k * interval)


def _queued(repairs):
    out = []
    while True:
        try:
            out.append(repairs.get(0.0))
        except Exception:
            return out


def test_reports_after_a_damaged_one_are_delivered_at_once_and_the_repair_when_it_comes():
    stream, repairs, got = _stream()
    for k in (1, 2, 4, 5, 6):                  # 3 damaged on the line
        stream.trigger(_trigger(k))
    pulses = [e for e in got if isinstance(e, TriggerPulse)]
    # today's in-order stream held 4, 5, 6 back until 3 came or was given up (seconds under a starved CPU)
    assert [(p.index, p.k, p.count) for p in pulses] == [(1, 1, 7), (2, 2, 14), (4, 4, 28), (5, 5, 35), (6, 6, 42)]
    assert [(j.kind, j.seq) for j in _queued(repairs)] == [("trigger", 3)]
    assert stream.still_missing("trigger", 3)
    stream.trigger(_trigger(3))                # the repair (GET_TRIGGER) answered, after newer ones
    last = [e for e in got if isinstance(e, TriggerPulse)][-1]
    assert (last.index, last.k, last.count) == (3, 3, 21)
    assert not stream.still_missing("trigger", 3)
    stream.trigger(_trigger(3))                # a second copy (the ask's retry also answered): once only
    stream.trigger(_trigger(5))
    assert len([e for e in got if isinstance(e, TriggerPulse)]) == 6
    assert stream.duplicates == 2


def test_a_report_given_up_is_lost_once_and_its_neighbours_were_never_held():
    stream, repairs, got = _stream()
    for k in (1, 2, 3, 5, 6):
        stream.trigger(_trigger(k))
    assert [e.k for e in got if isinstance(e, TriggerPulse)] == [1, 2, 3, 5, 6]
    stream.give_up("trigger", 4)               # the MCU no longer has it (NAK)
    stream.flush()
    assert [e for e in got if isinstance(e, LostEvent)] == [LostEvent("trigger", 4)]
    assert stream.lost == 1
    stream.trigger(_trigger(4))                # a copy after all: not delivered behind the loss it was counted as
    stream.trigger(_trigger(7))
    assert [e.index for e in got if isinstance(e, TriggerPulse)] == [1, 2, 3, 5, 6, 7]


def test_a_status_head_marks_the_newest_missing_and_a_gap_beyond_reach_is_skipped_once():
    stream, repairs, got = _stream()
    stream.trigger(_trigger(1))
    st = P.Status(seq=0, uptime_ms=1000, count=7, window_counts=0, motor_on=True, gate_a_clear=True,
                  gate_b_clear=True, duty_target=0, duty_now=0, faults=0, trigger_n=4, trigger_k=3,   # 2, 3 fired
                  rejects_pending=0, rejects_fired=0, event_head=0, crc_errors=0, framing_errors=0, overruns=0,
                  dropped_events=0)
    stream.note_status(st)
    # 2 asked again; 3, the newest, may still be on its way (a tick can fire while the status is sent)
    assert sorted(j.seq for j in _queued(repairs)) == [2]
    stream.trigger(_trigger(3))
    stream.trigger(_trigger(2))
    assert [e.index for e in got if isinstance(e, TriggerPulse)] == [1, 3, 2]
    stream.trigger(_trigger(300))              # 296 reports lost (a stalled reader): the oldest 41 beyond reach
    assert stream.lost == 300 - 4 - 255
    assert [e.index for e in got if isinstance(e, TriggerPulse)][-1] == 300
    assert len(_queued(repairs)) == 255         # the newest 255 asked again, no more


def test_out_of_order_bookkeeping_over_the_wrap():
    r = Resequencer(256, reach=4, ahead_max=16, in_order=False)
    r.reset(254)
    assert r.push(254, "a") == (["a"], [], [], False)
    assert r.push(1, "d") == (["d"], [255, 0], [], False)
    assert r.push(0, "c") == (["c"], [], [], False)
    assert r.push(0, "c") == ([], [], [], False) and r.duplicates == 1
    assert r.give_up(255) == ([], True) and r.give_up(255) == ([], False)
    assert r.push(255, "b") == ([], [], [], False)         # given up: not delivered after its loss
    assert r.push(2 + 17, "far") == ([], [], [], True) and r.refused == 1   # 17 past the next: refused
    ready, missing, skipped, _ = r.push(1 + 10, "x")       # a gap longer than the reach: its oldest skipped
    assert ready == ["x"] and skipped == [2, 3, 4, 5, 6] and missing == [7, 8, 9, 10]
    assert r.push(4, "late") == ([], [], [], False)        # skipped (the MCU no longer had it): not delivered


def test_frames_are_paired_while_a_damaged_report_waits_for_its_repair():
    """The daemon's side: the pairer takes the pulses as the link delivers them; a frame after the damaged
    report has its count at once (not after FrameCounts.ESTIMATE_AFTER_US, nor dropped at PAIRING_WAIT_S),
    the damaged one's frame by inference from its neighbours and then by its own report."""
    stream, _, got = _stream()
    pairer = TriggerPairer()

    def sink(e):
        if isinstance(e, TriggerPulse):
            pairer.add_trigger(e.index, e.count)

    stream._sink = sink
    order = collections.deque(list(range(1, 40)) + [41, 42, 43])      # 40 damaged
    while order:
        stream.trigger(_trigger(order.popleft()))
    assert pairer.encoder_for(42) == 42 * 7 and pairer.encoder_for(43) == 43 * 7
    assert pairer.encoder_for(40) == 40 * 7                # inferred across the gap (evenly spaced)
    assert pairer.trigger_gaps == 1
    stream.trigger(_trigger(40))                           # its repair
    assert pairer.encoder_for(40) == 40 * 7 and pairer.trigger_gaps == 0


def test_a_report_far_past_the_newest_is_refused_also_after_the_stream_ran_past_the_status_head():
    r = Resequencer(65536, reach=255, ahead_max=1024, in_order=False)
    r.reset(1)
    r.note_head(1)
    for k in range(1, 100):                    # the reports run on past the last status's head
        assert r.push(k, k)[0] == [k]
    assert r.push(100 + 1025, "bogus") == ([], [], [], True)   # a corrupted k whose CRC matched: refused
    assert r.push(100, 100)[0] == [100]

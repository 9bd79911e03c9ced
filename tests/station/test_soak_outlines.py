"""Issue 12 soak: after an MCU reset the first frame's step is off the old schedule (a count or two); the laser's
part ends must not take that step for the typical one (every later step was then a frame gap, no part closed
again, and the daemon measured nothing until it was restarted)."""

from stripeline.edge.daemon.outlines import Outlines

from station_util import SpanPipeline


def run(steps_after_reset):
    o = Outlines(SpanPipeline(), merge_counts=10, past=3)
    closed, c = [], 0
    for _ in range(20):                       # clear belt every 6 counts
        c += 6
        closed += o.add(c, [])
    for step in steps_after_reset:            # the MCU's new life: its first frame a count on
        c += step
        closed += o.add(c, [])
    part = (c + 30, c + 90)
    for _ in range(30):                       # a part passes, then clear belt
        c += 6
        closed += o.add(c, [part] if part[0] <= c <= part[1] else [])
    return closed, o


def test_a_short_step_after_a_reset_does_not_stop_parts_closing():
    closed, o = run([1])
    assert len(closed) == 1 and not o.open
    closed, o = run([])
    assert len(closed) == 1


def test_a_real_frame_gap_is_still_unseen_belt():
    o = Outlines(SpanPipeline(), merge_counts=10, past=3)
    c = 0
    for _ in range(10):
        c += 6
        o.add(c, [(c - 3, c + 3)] if c >= 36 else [])
    c += 60                                   # frames that never came
    assert o.add(c, []) == [] and len(o.open) == 1 and o.open[0].unseen == 60

"""Issue 12 soak under load: frames missing over the belt between two parts (unseen belt, not clear belt) ran one
laser outline on over both; cut as one window, its record's centre lay between the parts (one part with two
records, its neighbour lost). The entry gate saw two parts there: one window each."""

from stripeline.edge.daemon.windows import PartWindows

from station_util import SpanPipeline


class _Pipeline(SpanPipeline):
    min_padding_counts = 0
    ready_delay_counts = 400
    tops_lit_later = False


GATE_TO_LASER = 300
PAD = 10


def _run(parts, missing=()):
    """Parts as (first, last) counts at the laser; frames every 6 counts, none taken within `missing` spans."""
    w = PartWindows(_Pipeline(), virtual=False, gate_to_laser=GATE_TO_LASER, padding=PAD)
    for a, b in parts:                         # the gate saw each one, gate_to_laser counts upstream
        w.on_gate(True, a - GATE_TO_LASER)
        w.on_gate(False, b - GATE_TO_LASER)
    out = []
    for c in range(6, parts[-1][1] + 600, 6):
        if any(lo <= c <= hi for lo, hi in missing):
            continue
        out += w.advance(c, [(c - 2, c + 2)] if any(a <= c <= b for a, b in parts) else [])
    return out, w


def test_two_parts_with_the_frames_between_them_missing_are_cut_at_the_gates_windows():
    parts = [(600, 810), (900, 1110), (1200, 1400)]
    out, w = _run(parts, missing=[(805, 910)])         # the belt between parts 0 and 1 never seen
    spans = sorted((x.start, x.end) for x in out)
    # the two the outline ran over: their gate windows; the third, seen whole: the laser's own (its profiles'
    # spans reach 2 counts past the frames')
    assert spans == [(600 - PAD, 810 + PAD), (900 - PAD, 1110 + PAD), (1198 - PAD, 1400 + PAD)]
    assert w.disagreements["outline_split"] == 1 and w.disagreements["gate_only"] == 0
    split = [x for x in out if x.review]
    assert len(split) == 2 and all("spanned 2 parts" in x.review for x in split)
    assert all(x.gate_in >= 0 for x in out)
    # the third part, seen whole, is the laser's own window
    assert [x.review for x in out if x.start == 1198 - PAD] == [None]


def test_parts_seen_whole_are_one_window_each_as_before():
    parts = [(600, 810), (900, 1110)]
    out, w = _run(parts)
    assert sorted((x.start, x.end) for x in out) == [(588, 822), (888, 1122)]
    assert not any(x.review for x in out) and w.disagreements == {"laser_only": 0, "gate_only": 0, "outline_split": 0}


def test_parts_closer_than_the_lasers_merge_distance_are_the_gates_two():
    # 4 counts of belt between them, less than a frame's step: the laser joins them into one outline, the gate
    # saw the beam clear between
    parts = [(600, 810), (814, 1000)]
    out, w = _run(parts)
    assert sorted((x.start, x.end) for x in out) == [(590, 820), (804, 1010)]
    assert w.disagreements["outline_split"] == 1 and w.disagreements["gate_only"] == 0

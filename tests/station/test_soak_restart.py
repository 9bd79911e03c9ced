"""Issue 12 soak: a daemon killed with parts on their way. Its journal names them; the next daemon publishes
each one nobody measures as not measured (in its own counts), and none that either daemon measured."""

import json

import pytest

from stripeline.edge.daemon.journal import RESUMED, Journal, entries_of
from stripeline.edge.daemon.tracker import PartWindow
from stripeline.edge.daemon.windows import PartWindows

G2L = 250
OFFSET = 12_345          # the new link's counts minus the old one's (their origins differ)


def entry(gate_in, gate_out, pad=40):
    return {"start": gate_in + G2L - pad, "end": gate_out + G2L + pad, "gate_in": gate_in, "gate_out": gate_out}


def window(gate_in, gate_out, pad=40):
    return PartWindow(gate_in + G2L - pad, gate_out + G2L + pad, gate_in, gate_out)


def test_resume_publishes_only_the_parts_nobody_measures(tmp_path):
    j = Journal(tmp_path / "s.sqlite.journal.json")
    old = [entry(1000, 1180),      # finished by the old daemon just before the kill (its record is stored)
           entry(1400, 1593),      # under the laser at the kill: nobody can measure it
           entry(1800, 1977)]      # in the gate: the new daemon has its edges from the MCU's history
    j.write("a" * 16, 1700, old)
    prev = j.take()
    assert prev is not None and not j.path.exists()            # taken once
    known = [window(1800 + OFFSET, 1977 + OFFSET)]
    finished = [{"gate_in": 1000, "encoder_start": 1210, "encoder_end": 1470, "boot_id": "a" * 16}]
    out, exact = j.resume(prev, boot_id="b" * 16, encoder=1700 + OFFSET + 150, known=known, finished=finished)
    assert exact                                               # the entry both saw (same length) gives the offset
    assert len(out) == 1 and j.resumed == 1
    w = out[0]
    assert (w.start, w.end, w.gate_in, w.gate_out) == (1400 + G2L - 40 + OFFSET, 1593 + G2L + 40 + OFFSET,
                                                       1400 + OFFSET, 1593 + OFFSET)
    assert w.unseen and w.divert and w.review.startswith(RESUMED)
    # its own journal is no previous daemon's
    assert j.resume(prev, boot_id="a" * 16, encoder=0, known=[], finished=[]) == ([], False)


def test_a_part_in_the_gate_at_the_kill_gives_the_offset_by_its_entry_edge(tmp_path):
    j = Journal(tmp_path / "j.json")
    # the old daemon had one part under the laser and the next one blocking the gate (no clear edge yet)
    j.write("a" * 16, 1700, [entry(1400, 1593), {"start": 1800 + G2L - 40, "end": 1800 + G2L + 40,
                                                 "gate_in": 1800, "gate_out": None}])
    known = [window(1800 + OFFSET, 1990 + OFFSET)]      # the new daemon has that entry (and its clear edge)
    out, exact = j.resume(j.take(), boot_id="b" * 16, encoder=1700 + OFFSET + 90, known=known, finished=[])
    assert exact and [w.gate_in for w in out] == [1400 + OFFSET] and out[0].divert


def test_the_mcus_history_places_a_part_nobody_measures(tmp_path):
    j = Journal(tmp_path / "j.json")
    j.write("a" * 16, 1700, [entry(1400, 1593)])
    # the new daemon does not take that entry (it had reached the laser), but the MCU's history holds its edges
    anchors = [window(1400 + OFFSET, 1593 + OFFSET)]
    out, exact = j.resume(j.take(), boot_id="b" * 16, encoder=1700 + OFFSET + 300, known=[], finished=[],
                          anchors=anchors)
    assert exact and [w.gate_in for w in out] == [1400 + OFFSET]


def test_history_entries_pair_gate_a_edges():
    from stripeline.edge.daemon.journal import _history_entries
    from stripeline.edge.link import GateEdge

    class Link:
        start_history = [GateEdge("A", True, 100, 0, 1), GateEdge("B", True, 150, 0, 2),
                         GateEdge("A", False, 290, 0, 3), GateEdge("A", True, 500, 0, 4)]

    class Mcu:
        link = Link()

    assert [(w.gate_in, w.gate_out) for w in _history_entries(Mcu())] == [(100, 290), (500, 500)]
    assert _history_entries(None) == []


def test_resume_without_a_common_entry_estimates_the_place_and_does_not_divert(tmp_path):
    j = Journal(tmp_path / "j.json")
    j.write("a" * 16, 1700, [entry(1400, 1593)])
    out, exact = j.resume(j.take(), boot_id="b" * 16, encoder=1700 + OFFSET + 180, known=[], finished=[])
    assert not exact and len(out) == 1
    w = out[0]
    assert abs(w.gate_in - (1400 + OFFSET)) <= 200 and not w.divert and "estimated" in w.review


def test_a_journal_that_is_not_one_is_said_and_ignored(tmp_path):
    j = Journal(tmp_path / "j.json")
    j.path.write_text("{not json")
    assert j.take() is None and "not a journal" in j.resume_problem
    j2 = Journal(tmp_path / "k.json")
    j2.path.write_text(json.dumps({"boot_id": "x", "encoder": 1, "entries": [{"gate_in": 3}]}))
    assert j2.take() is None and j2.resume_problem
    assert Journal(tmp_path / "none.json").take() is None


class Stub:
    """A pipeline stand-in for PartWindows: no laser map, the hard bound in counts."""
    min_padding_counts = 40
    ready_delay_counts = 100
    tops_lit_later = False

    def part_spans(self, profile, gap):
        return []

    def clear_of(self, profile, a, b):
        return True

    def live(self, profile):
        import numpy as np
        return np.zeros(4)


def test_windows_release_a_resumed_part_once_the_laser_is_past_it_unless_a_cut_covers_it():
    pw = PartWindows(Stub(), virtual=False, gate_to_laser=G2L, padding=40)
    gone = PartWindow(5000, 5300, 4790, 5010, review=RESUMED, unseen=True)
    seen = PartWindow(6000, 6300, 5790, 6010, review=RESUMED, unseen=True)
    pw.add_ready([gone, seen])
    pw.on_gate(True, 5800)                      # the new daemon measures the second one after all
    pw.on_gate(False, 6000)
    assert pw.advance(5300, None) == []         # not yet past the hard bound
    assert pw.advance(5400, None) == [gone]
    cut = pw.advance(6300 + G2L + 100, None)    # the gate window, cut at its hard bound, covers `seen`
    assert [w.gate_in for w in cut] == [5800] and pw.resumed_measured == 1
    assert pw.advance(10_000, None) == []
    # what it has on its way, for its own journal
    pw.on_gate(True, 9000)
    assert entries_of(pw) == [{"start": 9000 + G2L - 40, "end": 9000 + G2L + 40, "gate_in": 9000, "gate_out": None}]


def test_the_mcus_own_count_gives_the_offset_while_it_lives(tmp_path):
    class Status:
        def __init__(self, uptime_ms):
            self.uptime_ms = uptime_ms

    class Link:
        def __init__(self, uptime_ms):
            self.start_status = Status(uptime_ms)

        def edge_count(self, raw):
            return raw + 1_000_000            # this link's origin

    j = Journal(tmp_path / "j.json")
    # the old link counted the MCU's u32 count 5000 as 2000 (its own origin); the belt has moved since
    j.write("a" * 16, 2100, [entry(1400, 1593)], mcu=[5000, 2000, 60_000])
    prev = j.take()
    out, exact = j.resume(prev, boot_id="b" * 16, encoder=5000 + 1_000_000 + 400, known=[], finished=[],
                          link=Link(61_500))
    assert exact and out[0].gate_in == 1400 + 1_000_000 + 3000 and out[0].divert
    # the MCU restarted since (its uptime went back): that count is another life's; estimated instead
    out, exact = j.resume(prev, boot_id="b" * 16, encoder=5000 + 1_000_000 + 400, known=[], finished=[],
                          link=Link(900))
    assert not exact and not out[0].divert


def test_a_journal_that_cannot_be_written_does_not_stop_the_station(tmp_path, caplog):
    j = Journal(tmp_path / "gone" / "j.json")              # its folder does not exist (a disk gone away)
    j.write("a" * 16, 1, [])
    j.write("a" * 16, 2, [])
    assert j.write_failing and sum("not written" in r.message for r in caplog.records) == 1
    (tmp_path / "gone").mkdir()
    j.write("a" * 16, 3, [])
    assert not j.write_failing and j.take()["encoder"] == 3


class Laser(Stub):
    """A stand-in that sees a part: a profile is (count, high?); a high one spans its own count."""

    def part_spans(self, profile, gap):
        count, high = profile
        return [(count, count)] if high else []


@pytest.mark.parametrize("left", [
    {"start": 1360, "end": 1640, "gate_in": None, "gate_out": None},           # its outline open, no gate window
    {"start": 1360, "end": 1392, "gate_in": 1126, "gate_out": None}])          # the gate blocked, no clear edge
def test_the_part_under_the_laser_at_the_kill_gets_one_record_its_tail_measured(tmp_path, left):
    # the old daemon did not know the part's end when it was killed: its journal entry ends at what it saw
    # (plus padding); the belt moved on ~200 counts before the new daemon's first count and its first frame
    # came 50 counts later and saw the part's tail 40 counts after that (the soak's seed 4 double), as a
    # laser-only part
    class Status:
        uptime_ms = 61_000

    class Link:
        start_status = Status()

        def edge_count(self, raw):
            return raw - 5000 + 1650 + OFFSET

    j = Journal(tmp_path / "j.json")
    j.write("a" * 16, 1650, [left], mcu=[5000, 1650, 60_000])
    now = 1650 + OFFSET + 200
    first = now + 50
    out, exact = j.resume(j.take(), boot_id="b" * 16, encoder=now, known=[], finished=[], link=Link(),
                          laser_at=first)
    assert exact and len(out) == 1 and out[0].start == 1360 + OFFSET
    pw = PartWindows(Laser(), virtual=False, gate_to_laser=G2L, padding=40)
    pw.add_ready(out)
    ready = []
    for c in range(first, first + 600, 10):           # the tail seen 40 counts in, for 60 counts, then clear belt
        ready += pw.advance(c, (c, first + 40 <= c < first + 100))
    # one record: the tail's cut (laser only, flagged for review), the journal's entry counted as measured
    assert len(ready) == 1, ready
    assert not ready[0].unseen and ready[0].review.startswith("gate/laser disagreement")
    assert ready[0].start == first + 40 - 40 and pw.resumed_measured == 1


def test_the_part_under_the_laser_at_the_kill_that_passed_unseen_is_published_as_not_measured(tmp_path):
    # the same kill, but the part's tail had passed before the new daemon's first frame: one not-measured record
    j = Journal(tmp_path / "j.json")
    j.write("a" * 16, 1650, [{"start": 1360, "end": 1640, "gate_in": None, "gate_out": None}])
    now = 1650 + OFFSET + 200
    out, _ = j.resume(j.take(), boot_id="b" * 16, encoder=now, known=[], finished=[])
    pw = PartWindows(Laser(), virtual=False, gate_to_laser=G2L, padding=40)
    pw.add_ready(out)
    ready = []
    for c in range(now, now + 600, 10):
        ready += pw.advance(c, (c, False))
    assert len(ready) == 1 and ready[0].unseen and ready[0].review.startswith(RESUMED)
    assert pw.resumed_measured == 0

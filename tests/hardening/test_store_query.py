"""`stripeline store`: a time range (--since .. --until), the summary (counts, statistics) against the parts
written, and a contradicting range refused as a usage error (exit 2)."""

from __future__ import annotations

import datetime as dt
import json
import math
import statistics

import pytest

from stripeline.edge.store import PartStore
from stripeline.proto.cli import main

T0 = dt.datetime(2026, 12, 16, 8, 0, tzinfo=dt.timezone.utc).timestamp()
PARTS = [("round", "pass", 0.0, 10.5), ("square", "fail", 1.0, 7.25), ("round", "fail", 2.0, float("nan")),
         ("square", "pass", 3.0, 3.0), ("round", "pass", 4.0, 12.0)]


@pytest.fixture()
def store(tmp_path):
    path = tmp_path / "parts.db"
    with PartStore(path, "st1") as s:
        for cls, decision, hours, height in PARTS:
            failed = [{"limit": "max_height_mm", "value": height, "min": None, "max": 6.0}] if decision == "fail" else []
            s.add({"class": cls, "decision": decision, "max_height_mm": height, "failed_limits": failed},
                  t=T0 + hours * 3600)
    return path


def seqs(capsys, argv):
    assert main(["store", "list", *argv, "--json"]) == 0
    return [json.loads(line)["seq"] for line in capsys.readouterr().out.splitlines()]


def test_a_time_range_keeps_since_and_drops_until(store, capsys):
    assert seqs(capsys, [str(store), "--until", "2026-12-16T10:00"]) == [1, 2]
    assert seqs(capsys, [str(store), "--since", "2026-12-16T09:00", "--until", "2026-12-16T11:00"]) == [2, 3]
    assert seqs(capsys, [str(store), "--since", "2026-12-16T09:00", "--until", "2026-12-16T11:00",
                         "--decision", "fail", "--class", "round"]) == [3]
    assert seqs(capsys, [str(store), "--last", "1", "--until", "2026-12-16T10:30"]) == [3]


def test_an_empty_or_backwards_range_is_a_usage_error(store, capsys):
    for since, until in (("2026-12-16T10:00", "2026-12-16T10:00"), ("2026-12-16T11:00", "2026-12-16T09:00")):
        assert main(["store", "list", str(store), "--since", since, "--until", until]) == 2
        err = capsys.readouterr().err
        assert "--until" in err and "must be after --since" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main(["store", "list", str(store), "--until", "soon"])
    assert exc.value.code == 2


def test_summary_counts_and_statistics_match_the_parts_written(store, capsys):
    assert main(["store", "summary", str(store), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["parts"] == 5
    assert got["by_class"] == {"round": 3, "square": 2} and got["by_decision"] == {"pass": 3, "fail": 2}
    assert got["failed_limits"] == {"max_height_mm": 2}
    heights = [h for *_, h in PARTS if math.isfinite(h)]
    m = got["measurements"]["max_height_mm"]
    assert m["n"] == 4 and m["unseen"] == 1
    assert m["mean"] == pytest.approx(statistics.fmean(heights))
    assert m["sd"] == pytest.approx(statistics.pstdev(heights))
    assert (m["min"], m["max"]) == (3.0, 12.0)
    assert got["first_t"] == T0 and got["last_t"] == T0 + 4 * 3600
    assert main(["store", "summary", str(store), "--decision", "pass", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["parts"] == 3 and got["measurements"]["max_height_mm"]["mean"] == pytest.approx((10.5 + 3 + 12) / 3)
    assert main(["store", "summary", str(store)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("5 parts, 2026-12-16T08:00:00.000Z") and "max_height_mm" in text and "unseen 1" in text

"""`stripeline store list|export`: filters, CSV/JSON lines against the parts written, read-only, clear errors."""

from __future__ import annotations

import csv
import datetime as dt
import hashlib
import json

import numpy as np
import pytest

from stripeline.edge.store import PartStore
from stripeline.proto.cli import main

T0 = dt.datetime(2026, 12, 16, 8, 0, tzinfo=dt.timezone.utc).timestamp()
# (class, decision, hours after T0, max height): the ground truth the commands must give back
PARTS = [("round", "pass", 0.0, 10.5), ("square", "fail", 1.0, 7.25), ("round", "fail", 2.0, float("nan")),
         ("square", "pass", 3.0, 3.0), ("round", "pass", 4.0, 12.0)]
# the part record's failed_limits as parts.recipe.limit_failures gives them (a bound not set is None)
FAILURES = {2: [{"limit": "max_height_mm", "value": 7.25, "min": None, "max": 6.0},
                {"limit": "slope_deg", "value": 31.5, "min": 0.0, "max": 30.0}]}


@pytest.fixture()
def store(tmp_path):
    path = tmp_path / "parts.db"
    with PartStore(path, "st1") as s:
        for n, (cls, decision, hours, height) in enumerate(PARTS, 1):
            s.add({"class": cls, "decision": decision, "max_height_mm": height, "centroid_mm": [1.5, -2.0],
                   "model_id": "=cmd()", "failed_limits": FAILURES.get(n, [])}, heightmap=np.ones((4, 4), np.float32), hm_meta={"pitch_mm": 0.5},
                  t=T0 + hours * 3600)
        s.mark_delivered(1)
    return path


def digest(path):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.parent.iterdir())
            if p.name.startswith(path.name)}


def listed(capsys, argv):
    assert main(["store", "list", *argv, "--json"]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_list_filters_by_class_decision_time_and_last(store, capsys):
    everything = listed(capsys, [str(store)])
    assert [(p["class"], p["decision"]) for p in everything] == [(c, d) for c, d, _, _ in PARTS]
    assert [p["seq"] for p in everything] == [1, 2, 3, 4, 5]
    assert everything[0]["delivered"] is not None and everything[1]["delivered"] is None
    assert everything[2]["max_height_mm"] is None          # NaN is not JSON: null
    assert all(len(p["uid"]) == 32 and p["boot_id"] == everything[0]["boot_id"] for p in everything)
    assert [p["seq"] for p in listed(capsys, [str(store), "--class", "round"])] == [1, 3, 5]
    assert [p["seq"] for p in listed(capsys, [str(store), "--decision", "fail"])] == [2, 3]
    assert everything[1]["failed_limits"] == FAILURES[2]
    assert [p["seq"] for p in listed(capsys, [str(store), "--class", "round", "--decision", "pass"])] == [1, 5]
    assert [p["seq"] for p in listed(capsys, [str(store), "--since", "2026-12-16T10:00"])] == [3, 4, 5]
    # the same instant in another zone
    assert [p["seq"] for p in listed(capsys, [str(store), "--since", "2026-12-16T11:00+01:00"])] == [3, 4, 5]
    assert [p["seq"] for p in listed(capsys, [str(store), "--last", "2"])] == [4, 5]
    assert [p["seq"] for p in listed(capsys, [str(store), "--last", "2", "--decision", "fail"])] == [2, 3]
    assert main(["store", "list", str(store), "--class", "square"]) == 0
    out, err = capsys.readouterr()
    assert len(out.splitlines()) == 2 and "2 parts" in err
    assert "max_height_mm=7.25 (max 6);slope_deg=31.5 (min 0, max 30)" in out.splitlines()[0]


def test_export_csv_and_jsonl_match_the_store_and_change_nothing(store, tmp_path, capsys):
    before = digest(store)
    out = tmp_path / "out.csv"
    assert main(["store", "export", str(store), "--format", "csv", "--out", str(out), "--decision", "pass"]) == 0
    rows = list(csv.DictReader(out.open(newline="")))
    assert [int(r["seq"]) for r in rows] == [1, 4, 5]
    assert [float(r["max_height_mm"]) for r in rows] == [10.5, 3.0, 12.0]
    assert rows[0]["time_utc"] == "2026-12-16T08:00:00.000Z"
    assert float(rows[1]["t"]) == pytest.approx(T0 + 3 * 3600)
    assert rows[0]["centroid_mm"] == "1.5;-2.0" and rows[0]["failed_limits"] == ""
    assert rows[0]["model_id"] == "'=cmd()"                 # never a spreadsheet formula
    assert not any("heightmap" in k or "pitch" in k for k in rows[0])
    fails = tmp_path / "fails.csv"
    assert main(["store", "export", str(store), "--format", "csv", "--out", str(fails), "--decision", "fail"]) == 0
    rows = list(csv.DictReader(fails.open(newline="")))
    assert [r["failed_limits"] for r in rows] == ["max_height_mm=7.25 (max 6);slope_deg=31.5 (min 0, max 30)", ""]
    jl = tmp_path / "out.jsonl"
    assert main(["store", "export", str(store), "--format", "jsonl", "--out", str(jl)]) == 0
    records = [json.loads(line) for line in jl.read_text().splitlines()]
    assert [r["class"] for r in records] == [c for c, _, _, _ in PARTS]
    assert "exported 5 parts" in capsys.readouterr().out
    # read-only: the database file is unchanged (SQLite may leave an empty WAL and its index beside it, as it
    # does for any reader of a WAL store)
    after = digest(store)
    assert after["parts.db"] == before["parts.db"]
    assert not (tmp_path / "parts.db-wal").exists() or (tmp_path / "parts.db-wal").stat().st_size == 0
    with PartStore(store, "st1") as s:                      # and the store still opens and counts its parts
        assert [p.seq for p in s.since(0)] == [1, 2, 3, 4, 5]


def test_bad_filters_are_usage_errors(store, capsys):
    for argv in (["--since", "yesterday"], ["--last", "0"], ["--last", "x"], ["--decision", "maybe"],
                 ["--since", "2026-12-16", "--last", "3"]):
        with pytest.raises(SystemExit) as exc:
            main(["store", "list", str(store), *argv])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "argument" in err and "Traceback" not in err, err
    with pytest.raises(SystemExit) as exc:
        main(["store", "export", str(store), "--format", "xml", "--out", "x"])
    assert exc.value.code == 2


def test_missing_or_foreign_files_are_refused_clearly(store, tmp_path, capsys):
    assert main(["store", "list", str(tmp_path / "nope.db")]) == 1
    assert "no such store file" in capsys.readouterr().err
    junk = tmp_path / "junk.db"
    junk.write_text("not sqlite at all " * 100)
    assert main(["store", "list", str(junk)]) == 1
    assert "not a readable part store" in capsys.readouterr().err
    import sqlite3
    other = tmp_path / "other.db"
    with sqlite3.connect(other) as db:
        db.execute("CREATE TABLE things (a)")
    assert main(["store", "list", str(other)]) == 1
    assert "not a stripeline part store" in capsys.readouterr().err
    assert main(["store", "export", str(store), "--format", "csv", "--out", str(store)]) == 1
    assert "the store itself" in capsys.readouterr().err
    assert main(["store", "export", str(store), "--format", "csv", "--out", str(tmp_path / "no" / "x.csv")]) == 1
    assert "does not exist" in capsys.readouterr().err

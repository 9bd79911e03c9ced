"""`stripeline store list|export`: the part store's history, filtered by time, class and decision, read-only."""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import math
import os
import sqlite3
import sys
import tempfile
import urllib.parse
from pathlib import Path

from stripeline.proto.argtypes import int_range
from stripeline.proto.partcsv import csv_columns, csv_row
from stripeline.proto.partcsv import failed_text as _failed
from stripeline.proto.partcsv import utc_text as _utc

from .errors import StripelineError
from stripeline.proto.errors import UsageError

# The columns every CSV export starts with; the part's other scalar measurements follow in the order first seen.
REQUIRED_COLUMNS = {"seq", "part_id", "station", "t", "record", "delivered", "uid", "boot_id"}
MAX_LAST = 10_000_000
# A spreadsheet runs a cell that starts with one of these as a formula: such text is exported with a leading '


class StoreReadError(StripelineError):
    """The store file cannot be read as a part store; the message names the file and what to do."""


def iso_time(text: str) -> float:
    """An argparse `type`: an ISO 8601 time (a time without a zone is UTC) -> seconds since the epoch."""
    try:
        when = dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an ISO 8601 time; give e.g. 2026-12-16T08:00 "
                                         f"(UTC unless it names a zone, e.g. +01:00)") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt.timezone.utc)
    return when.timestamp()


def add_filters(parser) -> None:
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--since", type=iso_time, metavar="ISO", help="parts measured at or after this time (UTC unless zoned)")
    which.add_argument("--last", type=int_range(1, MAX_LAST), metavar="N", help="only the newest N matching parts")
    parser.add_argument("--until", type=iso_time, metavar="ISO", help="parts measured before this time (UTC unless zoned)")
    parser.add_argument("--class", dest="part_class", metavar="C", help="only parts of this class")
    parser.add_argument("--decision", choices=("pass", "fail"), help="only passed or failed parts")


def register(subparsers) -> None:
    store = subparsers.add_parser("store", help="history of the station's part store: list and export (read-only)")
    sub = store.add_subparsers(dest="store_command", metavar="ACTION", required=True)
    ls = sub.add_parser("list", help="list stored parts, oldest first")
    ls.add_argument("store", metavar="STORE.db", help="the station's part store (station.toml [store] path)")
    add_filters(ls)
    ls.add_argument("--json", action="store_true", help="one JSON object per line instead of a table")
    ls.set_defaults(func=run_list)
    su = sub.add_parser("summary", help="counts by class and decision, and each measurement's statistics")
    su.add_argument("store", metavar="STORE.db", help="the station's part store")
    add_filters(su)
    su.add_argument("--json", action="store_true", help="the summary as one JSON object")
    su.set_defaults(func=run_summary)
    ex = sub.add_parser("export", help="export stored parts as CSV or JSON lines (no height maps)")
    ex.add_argument("store", metavar="STORE.db", help="the station's part store")
    ex.add_argument("--format", choices=("csv", "jsonl"), required=True, help="csv: one row per part; jsonl: one record per line")
    ex.add_argument("--out", required=True, metavar="FILE", help="file to write (replaced whole, never left half written)")
    add_filters(ex)
    ex.set_defaults(func=run_export)


def open_read_only(path) -> sqlite3.Connection:
    """The store's SQLite file opened read-only (mode=ro): nothing this command does can change it."""
    path = Path(path)
    if not path.is_file():
        raise StoreReadError(f"{path}: no such store file; give the [store] path of the station's station.toml")
    uri = f"file:{urllib.parse.quote(str(path.resolve()))}?mode=ro"
    try:
        db = sqlite3.connect(uri, uri=True)
        cols = {row[1] for row in db.execute("PRAGMA table_info(parts)")}
    except sqlite3.Error as exc:
        raise StoreReadError(f"{path}: not a readable part store ({exc}); is it the station's SQLite store?") from None
    if not REQUIRED_COLUMNS <= cols:
        db.close()
        missing = ", ".join(sorted(REQUIRED_COLUMNS - cols))
        raise StoreReadError(f"{path}: not a stripeline part store (no parts table with {missing}); "
                             f"give the [store] path of station.toml")
    return db


def query(db: sqlite3.Connection, *, since: float | None = None, until: float | None = None,
          last: int | None = None, part_class: str | None = None, decision: str | None = None):
    """The matching parts' rows (dicts: the published record plus seq, uid, boot_id, delivered), oldest first:
    measured in [since, until). With `last`, the newest `last` of them (at most `last` held in memory)."""
    sql = "SELECT seq, part_id, station, t, record, delivered, uid, boot_id FROM parts"
    where, params = [], []
    if since is not None:
        where.append("t >= ?")
        params.append(since)
    if until is not None:
        where.append("t < ?")
        params.append(until)
    if where:
        sql += " WHERE " + " AND ".join(where)
    sql += " ORDER BY seq DESC" if last else " ORDER BY seq"

    def matching():
        try:
            for seq, part_id, station, t, record, delivered, uid, boot_id in db.execute(sql, tuple(params)):
                try:
                    rec = json.loads(record)
                except ValueError:
                    rec = {}
                if not isinstance(rec, dict):
                    rec = {}
                if part_class is not None and rec.get("class") != part_class:
                    continue
                if decision is not None and rec.get("decision") != decision:
                    continue
                # the columns are the store's own truth; the record is what was published
                rec.update(seq=seq, id=part_id, station=station, t=t, uid=uid, boot_id=boot_id, delivered=delivered)
                yield rec
        except sqlite3.Error as exc:
            raise StoreReadError(f"reading the part store failed ({exc})") from None

    if not last:
        yield from matching()
        return
    newest = []
    for rec in matching():
        newest.append(rec)
        if len(newest) >= last:
            break
    yield from reversed(newest)


def _filters(args) -> dict:
    if args.until is not None and args.since is not None and args.until <= args.since:
        raise UsageError(f"--until ({_utc(args.until)}) must be after --since ({_utc(args.since)})")
    return {"since": args.since, "until": args.until, "last": args.last, "part_class": args.part_class,
            "decision": args.decision}


def _json_line(rec: dict) -> str:
    """Strict JSON (no NaN): a non-finite number, e.g. an unseen height, becomes null."""
    return json.dumps(_finite(rec), separators=(",", ":"), allow_nan=False, default=str)


def _finite(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def run_list(args) -> int:
    db = open_read_only(args.store)
    try:
        n = 0
        for rec in query(db, **_filters(args)):
            n += 1
            if args.json:
                print(_json_line(rec))
            else:
                print(f"{rec['seq']:>7} {_utc(rec.get('t')):<24} {str(rec.get('class', '?')):<14} "
                      f"{str(rec.get('decision', '?')):<4} {_failed(rec) or '-':<20} {rec.get('uid') or ''}")
        if not args.json:
            print(f"{n} parts", file=sys.stderr)
    finally:
        db.close()
    return 0


def run_export(args) -> int:
    out = Path(args.out)
    store = Path(args.store)
    if store.exists() and out.exists() and any(out.resolve() == Path(f"{store.resolve()}{tail}") for tail in ("", "-wal", "-shm")):
        raise StoreReadError(f"--out {out} is the store itself; give another file")
    if not out.parent.is_dir():
        raise StoreReadError(f"--out {out}: directory {out.parent} does not exist; create it first")
    db = open_read_only(store)
    filters = _filters(args)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", dir=out.parent)
    n = 0
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as f:
            if args.format == "csv":
                columns = csv_columns(query(db, **filters))     # a first pass for the header: records vary
                writer = csv.writer(f)
                writer.writerow(columns)
                for rec in query(db, **filters):
                    writer.writerow(csv_row(rec, columns))
                    n += 1
            else:
                for rec in query(db, **filters):
                    f.write(_json_line(rec) + "\n")
                    n += 1
        os.replace(tmp, out)
    except BaseException:
        os.unlink(tmp)
        raise
    finally:
        db.close()
    print(f"exported {n} parts to {out} ({args.format})")
    return 0


# the measurements summarised (the part record's; proto/zenoh.md)
MEASUREMENTS = ("max_height_mm", "mean_height_mm", "top_range_mm", "slope_deg", "volume_mm3", "footprint_mm2")


def summary(rows) -> dict:
    """Counts by class and decision, the limits broken, and each measurement's n, mean, sd, min, max (finite
    values only; `unseen` counts the others), over `rows` (query's records), in one pass."""
    out = {"parts": 0, "first_t": None, "last_t": None, "by_class": {}, "by_decision": {}, "failed_limits": {}}
    acc = {m: [0, 0.0, 0.0, math.inf, -math.inf, 0] for m in MEASUREMENTS}   # n, sum, sum sq, min, max, unseen
    for rec in rows:
        out["parts"] += 1
        t = rec.get("t")
        if isinstance(t, (int, float)):
            out["first_t"] = t if out["first_t"] is None else min(out["first_t"], t)
            out["last_t"] = t if out["last_t"] is None else max(out["last_t"], t)
        for key, field in (("by_class", "class"), ("by_decision", "decision")):
            name = str(rec.get(field, "?"))
            out[key][name] = out[key].get(name, 0) + 1
        for failure in rec.get("failed_limits") or ():
            if isinstance(failure, dict):
                name = str(failure.get("limit", "?"))
                out["failed_limits"][name] = out["failed_limits"].get(name, 0) + 1
        for m, a in acc.items():
            v = rec.get(m)
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                a[0] += 1
                a[1] += v
                a[2] += v * v
                a[3], a[4] = min(a[3], v), max(a[4], v)
            elif m in rec:
                a[5] += 1
    out["measurements"] = {}
    for m, (n, total, squares, lo, hi, unseen) in acc.items():
        if n or unseen:
            mean = total / n if n else None
            sd = math.sqrt(max(0.0, squares / n - mean * mean)) if n > 1 else None
            out["measurements"][m] = {"n": n, "mean": mean, "sd": sd, "min": lo if n else None,
                                      "max": hi if n else None, "unseen": unseen}
    return out


def run_summary(args) -> int:
    db = open_read_only(args.store)
    try:
        result = summary(query(db, **_filters(args)))
    finally:
        db.close()
    if args.json:
        print(_json_line(result))
        return 0
    n = result["parts"]
    print(f"{n} parts" + (f", {_utc(result['first_t'])} .. {_utc(result['last_t'])}" if n else ""))
    for key, what in (("by_decision", "decision"), ("by_class", "class"), ("failed_limits", "limit broken")):
        for name, count in sorted(result[key].items()):
            print(f"  {what:<12} {name:<16} {count:>7}  {100 * count / max(n, 1):5.1f}%")
    for m, st in result["measurements"].items():
        fmt = lambda v: "-" if v is None else f"{v:.3f}"
        print(f"  {m:<16} n {st['n']:>6}  mean {fmt(st['mean'])}  sd {fmt(st['sd'])}  min {fmt(st['min'])}  "
              f"max {fmt(st['max'])}" + (f"  unseen {st['unseen']}" if st["unseen"] else ""))
    return 0

"""The parts history as CSV for the dashboard's download: the same columns and cells as `stripeline store export`."""

from __future__ import annotations

import csv
import datetime as dt
import io
import math

# As edge/stripeline/edge/store_cli.py (the store export; the host cannot import the edge): BASE_COLUMNS first,
# then the parts' other scalar fields in the order first seen, failed_limits last; a cell a spreadsheet would
# run as a formula gets a leading '. tests/test_host_export.py checks the two give the same file.
BASE_COLUMNS = ("seq", "uid", "boot_id", "id", "station", "t", "time_utc", "delivered", "class", "decision")
FAILED_COLUMN = "failed_limits"
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def _utc(t) -> str:
    if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
        return ""
    return dt.datetime.fromtimestamp(t, dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _scalar(value):
    """A CSV cell: numbers and text as they are, a list of scalars joined by ';', anything else left out (None)."""
    if isinstance(value, bool) or value is None:
        return "" if value is None else str(value).lower()
    if isinstance(value, (int, float, str)):
        return value
    if isinstance(value, (list, tuple)) and all(isinstance(v, (int, float, str)) and not isinstance(v, bool) for v in value):
        return ";".join(str(v) for v in value)
    return None


def _limit_text(failure) -> str:
    if not isinstance(failure, dict):
        return str(failure)
    text = str(failure.get("limit", "?"))
    value = failure.get("value")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        text += f"={value:g}"
    bounds = [f"{side} {failure[side]:g}" for side in ("min", "max")
              if isinstance(failure.get(side), (int, float)) and not isinstance(failure.get(side), bool)]
    return text + (f" ({', '.join(bounds)})" if bounds else "")


def _failed(rec: dict) -> str:
    failed = rec.get("failed_limits", rec.get("failed"))
    if failed is None:
        return ""
    if not isinstance(failed, (list, tuple)):
        return str(failed)
    return ";".join(_limit_text(f) for f in failed)


def _cell(value):
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


def csv_columns(parts) -> list[str]:
    extra: dict[str, None] = {}
    for rec in parts:
        for key, value in rec.items():
            if key not in BASE_COLUMNS and key not in ("failed", FAILED_COLUMN, "sig") and _scalar(value) is not None:
                extra.setdefault(key)
    return [*BASE_COLUMNS, *extra, FAILED_COLUMN]


def parts_csv(parts: list[dict]) -> str:
    """Parts (as the `parts` queryable gives them: delivered, since this host has them) -> CSV text."""
    rows = [{**p, "delivered": 1} for p in parts]
    columns = csv_columns(rows)
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(columns)
    for rec in rows:
        row = []
        for col in columns:
            value = _utc(rec.get("t")) if col == "time_utc" else _failed(rec) if col == FAILED_COLUMN \
                else _scalar(rec.get(col))
            row.append(_cell("" if value is None else value))
        writer.writerow(row)
    return out.getvalue()

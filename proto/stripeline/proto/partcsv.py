"""The parts history as CSV rows: one home for the columns and cells of `stripeline store export` and the dashboard's download."""

from __future__ import annotations

import datetime as dt
import math

BASE_COLUMNS = ("seq", "uid", "boot_id", "id", "station", "t", "time_utc", "delivered", "class", "decision")
FAILED_COLUMN = "failed_limits"
# fields that never become columns: the old name of failed_limits, and a message's signature
NOT_COLUMNS = ("failed", FAILED_COLUMN, "sig")
# a cell a spreadsheet would run as a formula gets a leading ' (CSV injection)
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def utc_text(t) -> str:
    """A UNIX time as ISO 8601 UTC with milliseconds; '' for anything that is not a finite number."""
    if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
        return ""
    return dt.datetime.fromtimestamp(t, dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def failed_text(rec: dict) -> str:
    """The record's failed limits as text: 'max_height_mm=9.2 (max 8)' each (parts.recipe.limit_failures), ';'-joined."""
    failed = rec.get("failed_limits", rec.get("failed"))
    if failed is None:
        return ""
    if not isinstance(failed, (list, tuple)):
        return str(failed)
    return ";".join(_limit_text(f) for f in failed)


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


def _scalar(value):
    """A CSV cell: numbers and text as they are, a list of scalars joined by ';', anything else left out (None)."""
    if isinstance(value, bool) or value is None:
        return "" if value is None else str(value).lower()
    if isinstance(value, (int, float, str)):
        return value
    if isinstance(value, (list, tuple)) and all(isinstance(v, (int, float, str)) and not isinstance(v, bool) for v in value):
        return ";".join(str(v) for v in value)
    return None


def _cell(value):
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


def csv_columns(rows) -> list[str]:
    """BASE_COLUMNS first, then the records' other scalar fields in the order first seen, failed_limits last."""
    extra: dict[str, None] = {}
    for rec in rows:
        for key, value in rec.items():
            if key not in BASE_COLUMNS and key not in NOT_COLUMNS and _scalar(value) is not None:
                extra.setdefault(key)
    return [*BASE_COLUMNS, *extra, FAILED_COLUMN]


def csv_row(rec: dict, columns: list[str]) -> list:
    row = []
    for col in columns:
        if col == "time_utc":
            value = utc_text(rec.get("t"))
        elif col == FAILED_COLUMN:
            value = failed_text(rec)
        else:
            value = _scalar(rec.get(col))
        row.append(_cell("" if value is None else value))
    return row

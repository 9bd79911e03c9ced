"""The parts history as CSV for the dashboard's download: the same columns and cells as `stripeline store export`."""

from __future__ import annotations

import csv
import io

from stripeline.proto.partcsv import csv_columns, csv_row


def parts_csv(parts: list[dict]) -> str:
    """Parts (as the `parts` queryable gives them: delivered, since this host has them) -> CSV text."""
    rows = [{**p, "delivered": 1} for p in parts]
    columns = csv_columns(rows)
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(columns)
    for rec in rows:
        writer.writerow(csv_row(rec, columns))
    return out.getvalue()

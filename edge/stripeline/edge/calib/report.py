"""How every `stripeline calibrate` step reports: progress lines on standard error, the report as text or --json."""

from __future__ import annotations

import json
import sys

import numpy as np


def step_progress(args):
    """What a step says as it goes: a tqdm counter with the newest message on a terminal, a line per message
    otherwise (a log), nothing with --quiet."""
    if args.quiet:
        return None
    if sys.stderr.isatty():
        from ..progress import Progress

        return Progress(f"calibrate {args.step}", stream=sys.stderr, tty=True).step
    return lambda msg: print(f"calibrate {args.step}: {msg}", file=sys.stderr, flush=True)


def jsonable(value):
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


def emit_report(args, report: dict, text: str) -> None:
    if args.json:
        print(json.dumps(jsonable(report), indent=2))
    else:
        print(text)

"""Number types for the command line: finite, in a range, with a message that says what to give instead.

One home for the rule "every CLI number is checked for type, finiteness and range": each command's
`add_argument(..., type=finite_float(0, 90, "deg"))`. argparse prefixes the option's name, so a bad value
reads `argument --max-tilt: nan is not a finite number; give 0..90 deg` and the command exits with 2.
"""

from __future__ import annotations

import argparse
import math


def _bound_text(lo, hi, unit: str, lo_open: bool, hi_open: bool) -> str:
    """'0..90 deg', 'more than 0 up to 1e+09 s', 'at least 1', ...: the range in words an operator reads."""
    tail = f" {unit}" if unit else ""
    if lo is not None and hi is not None and not lo_open and not hi_open:
        return f"{lo:g}..{hi:g}{tail}"
    words = []
    if lo is not None:
        words.append(f"{'more than' if lo_open else 'at least'} {lo:g}")
    if hi is not None:
        words.append(f"{'less than' if hi_open else 'at most'} {hi:g}")
    return (" and ".join(words) or "any finite number") + tail


def finite_float(lo: float | None = None, hi: float | None = None, unit: str = "", *,
                 lo_open: bool = False, hi_open: bool = False):
    """An argparse `type` for a finite float within [lo, hi] (either end None: unbounded; *_open: excluded)."""
    bounds = _bound_text(lo, hi, unit, lo_open, hi_open)

    def parse(text: str) -> float:
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not a number; give {bounds}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text} is not a finite number; give {bounds}")
        if (lo is not None and (value < lo or (lo_open and value == lo))) or \
                (hi is not None and (value > hi or (hi_open and value == hi))):
            raise argparse.ArgumentTypeError(f"{text} is out of range; give {bounds}")
        return value

    parse.__name__ = "finite number"
    return parse


def int_range(lo: int | None = None, hi: int | None = None, unit: str = ""):
    """An argparse `type` for a whole number within [lo, hi] (either end None: unbounded)."""
    bounds = _bound_text(lo, hi, unit, False, False)

    def parse(text: str) -> int:
        try:
            value = int(text.strip(), 10)
        except (AttributeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number; give {bounds}") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{text} is out of range; give {bounds}")
        return value

    parse.__name__ = "whole number"
    return parse

"""The command line's conventions in one home: one flag name per concept, the old spellings as hidden aliases.

Names (tests/test_cli_conventions.py walks every command's --help against them):
  --calib FILE     a calibration the command reads (station calibration.json, one-shot rig)
  --duration S     how long a command runs or waits
  --out PATH       where results go; a folder for commands writing several files
  --json           the report as JSON on standard output (every command that prints a report)
"""

from __future__ import annotations

import argparse

# old spelling -> the one name now used (kept working, hidden from --help)
RENAMED = {"--camera": "--calib", "--rig": "--calib", "--seconds": "--duration"}


def renamed(parser: argparse.ArgumentParser, name: str, *old: str, required: bool = False, **kwargs):
    """Add option `name` (kwargs as add_argument's) and each `old` spelling as a hidden alias of it (same dest,
    not in --help). `required`: one of them must be given; the error names `name` only."""
    group = parser.add_mutually_exclusive_group(required=required)
    action = group.add_argument(name, **kwargs)
    alias = {k: v for k, v in kwargs.items() if k in ("type", "nargs", "action", "choices", "metavar", "const")}
    for spelling in old:
        group.add_argument(spelling, dest=action.dest, help=argparse.SUPPRESS, default=argparse.SUPPRESS, **alias)
    return action


def add_json(parser: argparse.ArgumentParser, what: str = "the report") -> None:
    parser.add_argument("--json", action="store_true", help=f"print {what} as JSON on standard output")

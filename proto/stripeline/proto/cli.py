"""The `stripeline` command: one argparse tree whose commands come from the installed parts' manifests.

Each part (stripeline-edge, -host, -sim) names a manifest in the `stripeline.commands` entry-point group:
a dict `word -> (summary, ("module[:function]", ...))`. The summaries make `stripeline --help` without
importing any area; only the modules of the command being run are imported, each calling its
`register(subparsers)` (or the function named after the colon),
adding its subcommands with `set_defaults(func=handler)` (a handler takes the parsed args and returns an
exit code). Two parts may add leaves to one word (`calibrate render` comes from the simulators):
they share the word's sub-parsers through `command_group`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from importlib.metadata import entry_points

from . import __version__
from .errors import StripelineError, UsageError

# Before any command imports numpy: the station's matrix products are small (per part, per frame), and
# OpenBLAS's worker threads spin on the second core after each one, stealing it from the daemon's own threads
# (capture, the colour head) and doubling the CPU a part costs (docs/colour.md). Set the variable to override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ENTRY_POINT_GROUP = "stripeline.commands"
# Parts in the order their manifests are read: the first part to name a word gives its summary.
PART_ORDER = ("proto", "edge", "host", "sim")


def command_table() -> dict[str, tuple[str, list[str]]]:
    """word -> (summary, modules that register it), merged over every installed part's manifest."""
    found = sorted(entry_points(group=ENTRY_POINT_GROUP),
                   key=lambda ep: (PART_ORDER.index(ep.name) if ep.name in PART_ORDER else len(PART_ORDER), ep.name))
    table: dict[str, tuple[str, list[str]]] = {}
    for ep in found:
        manifest = ep.load()
        for word, (summary, modules) in manifest.items():
            if word in table:
                table[word][1].extend(modules)
            else:
                table[word] = (summary, list(modules))
    return table


def command_group(subparsers, word: str, *, help: str, dest: str, metavar: str = "ACTION", **kwargs):
    """The sub-parsers of command `word`, made by whichever module registers it first and shared after."""
    parser = subparsers.choices.get(word)
    if parser is None:
        parser = subparsers.add_parser(word, help=help, **kwargs)
        parser.set_defaults(func=lambda args: parser.print_help() or 2)
    group = getattr(parser, "stripeline_subcommands", None)
    if group is None:
        group = parser.add_subparsers(dest=dest, metavar=metavar)
        parser.stripeline_subcommands = group
    return group


def _word_of(argv: list[str]) -> str | None:
    for arg in argv:
        if not arg.startswith("-"):
            return arg
        if arg in ("-h", "--help", "--version"):
            return None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser for `argv`: the named command in full, every other command as its summary only."""
    parser = argparse.ArgumentParser(prog="stripeline", description="Open structured-light inspection station.")
    parser.add_argument("--version", action="version", version=f"stripeline {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    table = command_table()
    word = _word_of(list(sys.argv[1:] if argv is None else argv))
    if word in table:
        for spec in table[word][1]:
            module, _, function = spec.partition(":")
            getattr(importlib.import_module(module), function or "register")(subparsers)
    for other, (summary, _) in table.items():
        if other not in subparsers.choices:
            placeholder = subparsers.add_parser(other, help=summary, add_help=False)
            placeholder.set_defaults(func=lambda args: parser.print_help() or 2)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        if not command_table():
            print("stripeline: no commands installed: install a part (pip install ./edge, ./host or ./sim)",
                  file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        parser.print_usage(sys.stderr)
        print(f"stripeline: error: {exc}", file=sys.stderr)
        return 2
    except StripelineError as exc:
        print(f"stripeline: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader of our output went away (e.g. `| head`): not an error of ours.
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())

"""The `stripeline` command: one argparse tree, each subsystem registering its own subcommands."""

import argparse
import importlib
import sys

from .errors import StripelineError

# Each module here exposes `register(subparsers)`, adding its subcommands with
# `set_defaults(func=handler)`; a handler takes the parsed args and returns an exit code.
COMMAND_MODULES = [
    "stripeline.edge.laser.cli",
    "stripeline.host.cli",
    "stripeline.edge.devices",
    "stripeline.edge.daemon.cli",
    "stripeline.demo",
    "stripeline.edge.calib.cli",
    "stripeline.edge.oneshot.cli",
    "stripeline.edge.learn.cli",
    "stripeline.edge.link.cli",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stripeline", description="Open structured-light inspection station.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"stripeline {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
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

"""CLI for the edge: `stripeline edge run`, `stripeline record`, `stripeline router`."""

from __future__ import annotations

import sys

from stripeline.proto.argtypes import finite_float
from stripeline.proto.session import add_zenoh_args, endpoints_from_args, session_options, wait_until_stopped


def register(subparsers) -> None:
    edge = subparsers.add_parser("edge", help="the edge daemon")
    sub = edge.add_subparsers(dest="edge_command", metavar="ACTION", required=True)
    run = sub.add_parser("run", help="run a station from its station.toml (examples/station.toml)")
    run.add_argument("--config", required=True, help="station.toml")
    run.add_argument("--duration", type=finite_float(0, 1e9, "s", lo_open=True), default=None, help="stop after this many seconds (default: until Ctrl-C)")
    run.add_argument("--json", action="store_true",
                     help="print the run's summary (parts, frames, drops, store) as JSON at the end")
    add_zenoh_args(run)
    run.set_defaults(func=run_edge)

    rec = subparsers.add_parser("record", help="save a live session as a scan recording (replay it with the same pipeline)")
    rec.add_argument("--config", required=True, help="station.toml whose camera and MCU to record")
    rec.add_argument("--out", required=True, help="recording directory to create")
    rec.add_argument("--duration", type=finite_float(0, 86_400, "s", lo_open=True), default=10.0, help="seconds to record (default 10)")
    add_zenoh_args(rec)
    rec.set_defaults(func=run_record)



def _overrides(args, config):
    mode, connect, listen = endpoints_from_args(args)
    if args.connect is not None:
        config.connect = connect
    if args.listen is not None:
        config.listen = listen
    if args.mode != "peer":
        config.zenoh_mode = mode
    config.zenoh_options = session_options(args)     # --zenoh-config FILE, --cfg KEY:VALUE
    return config


def run_edge(args) -> int:
    from .config import StationConfig
    from .station import Station

    config = _overrides(args, StationConfig.load(args.config))
    with Station(config, open_timeout_s=args.duration) as station:
        print(f"edge {config.station}: running (zenoh {config.zenoh_mode}, listen {config.listen}, "
              f"connect {config.connect}); Ctrl-C stops", flush=True, file=sys.stderr if args.json else sys.stdout)
        for warning in station.source.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        wait_until_stopped(args.duration, station.daemon.finished)
        c = station.daemon.counters
        store = station.store.stats()
    if args.json:
        import dataclasses
        import json

        print(json.dumps({"station": config.station, **dataclasses.asdict(c), "store": store}, default=str))
    else:
        print(f"edge {config.station}: stopped after {c.parts} parts, {c.frames_captured} frames "
              f"({c.dropped_capture} dropped at capture, {c.dropped_processing} at processing)")
    if store["store_failures"] or store["parts_lost"]:
        # the disk refused parts during the run: say what became of them (the log has the details)
        print(f"edge {config.station}: the store refused {store['store_failures']} parts (published from memory); "
              f"{store['parts_held']} were still unwritten at the end, {store['parts_lost']} lost", file=sys.stderr)
    return 0


def run_record(args) -> int:
    from .config import StationConfig
    from .station import Station

    config = _overrides(args, StationConfig.load(args.config))
    with Station(config, record_to=args.out, open_timeout_s=args.duration) as station:
        print(f"recording {config.station} into {args.out} for {args.duration:g} s", flush=True)
        wait_until_stopped(args.duration, station.daemon.finished)
        n = station.daemon.counters.frames_processed
        colour = station.daemon.colour
        shots = f" and {colour.shots} colour shots" if colour is not None else ""
    print(f"recorded {n} frames{shots} into {args.out}")
    return 0

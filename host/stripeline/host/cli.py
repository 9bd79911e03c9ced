"""CLI for the host side: `stripeline host web`, `stripeline host watch` and `stripeline router`."""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time

from stripeline.proto.signing import load_keys
from stripeline.proto.argtypes import finite_float, int_range
from stripeline.proto.session import (add_zenoh_args, close_session, endpoints_from_args, open_session, open_session_within,
                                      session_options, wait_until_stopped)

from .guard import WebOptions
from .model import SILENT_S, HostModel

DEMO_EDGE = "tcp/127.0.0.1:7447"


def register(subparsers) -> None:
    host = subparsers.add_parser("host", help="dashboards that watch stations over Zenoh")
    sub = host.add_subparsers(dest="host_command", metavar="VIEW", required=True)
    web = sub.add_parser("web", help="live web dashboard (default http://127.0.0.1:8080/)")
    web.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    web.add_argument("--port", type=int_range(1, 65535), default=8080, help="port to serve on (default 8080)")
    web.add_argument("--stations", default="*", help="station id or key pattern to show (default all)")
    d = WebOptions()
    web.add_argument("--expose", action="store_true",
                     help="allow --host beyond loopback (then --tls-cert/--tls-key or --plaintext); see docs/security.md")
    web.add_argument("--tls-cert", metavar="PEM", help="serve HTTPS with this certificate chain (with --tls-key)")
    web.add_argument("--tls-key", metavar="PEM", help="the certificate's private key")
    web.add_argument("--plaintext", action="store_true",
                     help="with --expose and no TLS: accept that tokens cross the network unencrypted")
    web.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                     help="a further name the browser may reach the dashboard by (Host header; repeatable)")
    web.add_argument("--command-rate", type=_positive, default=d.command_rate, metavar="PER_S",
                     help=f"commands per second per client (default {d.command_rate:g}; over it: 429)")
    web.add_argument("--command-burst", type=_count, default=d.command_burst, metavar="N",
                     help=f"commands a client may send at once (default {d.command_burst})")
    web.add_argument("--auth-failures-per-min", type=_positive, default=d.auth_failure_rate * 60, metavar="N",
                     help=f"refused tokens per minute per client before its commands get 429 "
                          f"(default {d.auth_failure_rate * 60:g}, {d.auth_failure_burst} at once)")
    web.add_argument("--silent-after", type=finite_float(0, 86400, "s", lo_open=True), default=SILENT_S, metavar="S",
                     help=f"raise 'station gone silent' when a station sends no status for this long "
                          f"(default {SILENT_S:g} s)")
    add_keys_arg(web)
    add_zenoh_args(web, connect=[DEMO_EDGE])
    web.set_defaults(func=run_web)
    watch = sub.add_parser("watch", help="live terminal view")
    watch.add_argument("--duration", type=finite_float(0, 1e9, "s", lo_open=True), default=None,
                       help="stop after this many seconds (exit 1 if no station answered)")
    watch.add_argument("--stations", default="*", help="station id or key pattern to show (default all)")
    watch.add_argument("--json", action="store_true", help="one JSON object a line: parts, status, online/offline")
    add_keys_arg(watch)
    add_zenoh_args(watch, connect=[DEMO_EDGE])
    watch.set_defaults(func=run_watch)


def register_router(subparsers) -> None:
    router = subparsers.add_parser("router", help="a Zenoh router (Python, mode=router) relaying between stations and hosts")
    router.add_argument("--duration", type=finite_float(0, None, "s", lo_open=True), default=None, help="stop after this many seconds")
    add_zenoh_args(router, listen=["tcp/127.0.0.1:7446"], mode="router")
    router.set_defaults(func=run_router)


def add_keys_arg(parser) -> None:
    parser.add_argument("--keys", metavar="TOML", default=None,
                        help="stations' signing keys ([keys] station = \"hex\", a 0600 file): parts and status "
                             "from those stations are refused unless signed with their key (docs/security.md)")


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= value <= 10_000:
        raise argparse.ArgumentTypeError(f"{text!r} must be from 1 to 10000")
    return value


def _keys(args) -> dict:
    return load_keys(args.keys) if getattr(args, "keys", None) else {}


def run_web(args) -> int:
    from .guard import exposure
    from .web import serve

    options = WebOptions(expose=args.expose, tls_cert=args.tls_cert, tls_key=args.tls_key, plaintext=args.plaintext,
                         allow_hosts=tuple(args.allow_host), command_rate=args.command_rate,
                         command_burst=args.command_burst, auth_failure_rate=args.auth_failures_per_min / 60.0)
    exposure(args.host, args.port, options)     # refuse before opening anything
    keys = _keys(args)
    session = open_session(*endpoints_from_args(args), **session_options(args))
    model = HostModel(session, args.stations, keys=keys, silent_s=args.silent_after).start()
    try:
        asyncio.run(serve(model, args.host, args.port, ready=lambda url: print(f"dashboard: {url}", flush=True),
                          options=options, warn=lambda text: print(text, file=sys.stderr, flush=True)))
    except KeyboardInterrupt:
        pass
    finally:
        model.close()
        close_session(session)
    return 0


def run_watch(args) -> int:
    from .watch import watch

    keys = _keys(args)
    mode, connect, listen = endpoints_from_args(args)
    start = time.monotonic()
    # a client's open waits for its router: bounded by --duration, and said after 5 s rather than hanging mute
    session = open_session_within(args.duration, mode, connect, listen, **session_options(args), on_slow=lambda: print(
        f"host watch: no answer from {connect} after 5 s (mode {mode}); still trying, Ctrl-C stops", file=sys.stderr, flush=True))
    if session is None:
        print(f"host watch: nothing answered at {connect} within {args.duration:g} s (mode {mode}: is the router "
              f"or edge running?)", file=sys.stderr)
        return 1
    model = HostModel(session, args.stations, keys=keys).start()
    try:
        left = None if args.duration is None else max(0.0, args.duration - (time.monotonic() - start))
        return watch(model, left, as_json=args.json)
    except KeyboardInterrupt:
        return 0
    finally:
        model.close()
        close_session(session)


def run_router(args) -> int:
    mode, connect, listen = endpoints_from_args(args)
    session = open_session(mode, connect, listen, **session_options(args))
    try:
        print(f"router: listening on {listen}, connected to {connect}; Ctrl-C stops", flush=True)
        wait_until_stopped(args.duration)
    finally:
        close_session(session)
    return 0

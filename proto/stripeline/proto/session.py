"""Zenoh sessions as every stripeline program opens them: the -e/-l/-m flags, the config, a bounded close."""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time

import zenoh

from .errors import StripelineError

log = logging.getLogger(__name__)

# A Zenoh JSON5 config file every stripeline program starts from when this is set: access control, TLS, user/
# password auth for a plant network (docs/security.md). Mode and endpoints still come from the flags.
CONFIG_ENV = "STRIPELINE_ZENOH_CONFIG"


class ZenohError(StripelineError):
    """A Zenoh session could not be set up; the message names the endpoint or setting at fault."""


def add_zenoh_args(parser, listen=(), connect=(), mode: str = "peer") -> None:
    """The flags every stripeline network program takes (zenoh-python example style)."""
    parser.add_argument("-e", "--connect", action="append", default=None, metavar="ENDPOINT",
                        help=f"endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; default {list(connect) or 'none'})")
    parser.add_argument("-l", "--listen", action="append", default=None, metavar="ENDPOINT",
                        help=f"endpoint to listen on (repeatable; default {list(listen) or 'none'})")
    parser.add_argument("-m", "--mode", choices=("peer", "client", "router"), default=mode,
                        help=f"Zenoh mode (default {mode}); ${CONFIG_ENV} may name a Zenoh JSON5 config to "
                             f"start from: access control, TLS, user/password (docs/security.md)")
    parser.set_defaults(_zenoh_defaults={"listen": list(listen), "connect": list(connect)})


def endpoints_from_args(args) -> tuple[str, list[str], list[str]]:
    defaults = getattr(args, "_zenoh_defaults", {"listen": [], "connect": []})
    listen = args.listen if args.listen is not None else defaults["listen"]
    connect = args.connect if args.connect is not None else defaults["connect"]
    return args.mode, list(connect), list(listen)


def zenoh_config(mode: str = "peer", connect=(), listen=()) -> zenoh.Config:
    """Peer mode with explicit endpoints and no multicast scouting (shared/notes/zenoh.md A1, A7.5)."""
    for ep in list(connect) + list(listen):
        if "/" not in ep:
            raise ZenohError(f"endpoint {ep!r} needs a protocol, e.g. tcp/127.0.0.1:7447")
    conf = _base_config()
    try:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if mode == "client" and connect:
            # a client retries its router instead of failing at once when the router starts later
            conf.insert_json5("connect/timeout_ms", "-1")
    except zenoh.ZError as exc:
        raise ZenohError(f"bad Zenoh setting: {exc}") from None
    return conf


def _base_config() -> zenoh.Config:
    path = os.environ.get(CONFIG_ENV)
    if not path:
        return zenoh.Config()
    try:
        return zenoh.Config.from_file(path)
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise ZenohError(f"{CONFIG_ENV}={path}: not a readable Zenoh JSON5 config ({exc}); fix it or unset "
                         f"{CONFIG_ENV}") from None


def open_session(mode: str = "peer", connect=(), listen=()) -> zenoh.Session:
    try:
        return zenoh.open(zenoh_config(mode, connect, listen))
    except zenoh.ZError as exc:
        raise ZenohError(f"cannot open a Zenoh session (mode {mode}, listen {list(listen)}, connect {list(connect)}): "
                         f"{exc}; is the port already in use, or the router down?") from None


def close_session(session: zenoh.Session, timeout: float = 5.0) -> bool:
    """Close with a bound: close() can hang for ~10 s on a lossy link (zenoh #2675); never hang the exit."""
    done = threading.Event()

    def closer():
        try:
            session.close()
        finally:
            done.set()

    threading.Thread(target=closer, name="zenoh-close", daemon=True).start()
    ok = done.wait(timeout)
    if not ok:
        log.warning("Zenoh session did not close within %.1f s; leaving it to the process exit", timeout)
    return ok


def wait_until_stopped(duration: float | None, done: threading.Event | None = None) -> None:
    """Block until Ctrl-C / SIGTERM, `duration` elapses, or `done` is set; SIGTERM is turned into a clean stop."""
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *a: stop.set())
    end = None if duration is None else time.monotonic() + duration
    try:
        while not stop.is_set() and (end is None or time.monotonic() < end) and not (done and done.is_set()):
            stop.wait(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)

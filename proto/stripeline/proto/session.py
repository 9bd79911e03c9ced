"""Zenoh sessions as every stripeline program opens them: the -e/-l/-m/-c/--cfg flags, the config, a bounded close."""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import signal
import threading
import time

import zenoh

from .errors import StripelineError

log = logging.getLogger(__name__)

# A Zenoh JSON5 config file every stripeline program starts from when this is set: access control, TLS, user/
# password auth for a plant network (docs/security.md). Mode and endpoints still come from the flags.
# `-c/--config FILE` (or `--zenoh-config FILE`) wins over it; `--cfg KEY:VALUE` settings are applied last.
CONFIG_ENV = "STRIPELINE_ZENOH_CONFIG"
CONFIG_FLAGS = ("-c", "--config", "--zenoh-config")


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
    # -c/--config as in zenoh's own tools, unless the command's --config is its own (edge run: station.toml);
    # then only --zenoh-config, so that -c beside --config never means a different file
    taken = getattr(parser, "_option_string_actions", {})
    flags = CONFIG_FLAGS if "--config" not in taken and "-c" not in taken else CONFIG_FLAGS[-1:]
    parser.add_argument(*flags, dest="zenoh_config_file",
                        default=None, metavar="FILE",
                        help=f"a Zenoh JSON5 config file to start from (wins over ${CONFIG_ENV}); mode and "
                             f"endpoints still come from -m/-e/-l")
    parser.add_argument("--cfg", action="append", type=config_setting, default=[], metavar="KEY:VALUE",
                        dest="zenoh_settings",
                        help="a Zenoh config setting applied last, its value JSON5, e.g. "
                             "--cfg 'scouting/multicast/enabled:false' (repeatable)")
    parser.set_defaults(_zenoh_defaults={"listen": list(listen), "connect": list(connect)})


def endpoints_from_args(args) -> tuple[str, list[str], list[str]]:
    defaults = getattr(args, "_zenoh_defaults", {"listen": [], "connect": []})
    listen = args.listen if args.listen is not None else defaults["listen"]
    connect = args.connect if args.connect is not None else defaults["connect"]
    return args.mode, list(connect), list(listen)


def session_options(args) -> dict:
    """The keyword options of `open_session` given by the -c/--cfg flags of `add_zenoh_args`."""
    return {"config_file": getattr(args, "zenoh_config_file", None),
            "settings": tuple(getattr(args, "zenoh_settings", None) or ())}


def _reason(exc: Exception) -> str:
    """zenoh's error text without its Rust wrapping and source location: 'unknown key', 'expected a boolean'."""
    text = str(exc)
    found = re.search(r'msg: "((?:[^"\\]|\\.)*)"', text) or re.search(r'Str\("((?:[^"\\]|\\.)*)"\)', text)
    reason = found.group(1).replace('\\"', '"') if found else re.sub(r" at /\S+:\d+\.?$", "", text)
    return " ".join(reason.split())


def split_setting(text: str) -> tuple[str, str]:
    """'KEY:VALUE' -> (key, value); the key (a/b/c) has no colon, the value (JSON5) may."""
    key, sep, value = text.partition(":")
    key, value = key.strip().strip("/"), value.strip()
    if not sep or not key or not value:
        raise ValueError(f"{text!r} is not KEY:VALUE; give e.g. 'scouting/multicast/enabled:false' "
                         f"(the value is JSON5: strings in quotes)")
    return key, value


def apply_setting(conf: zenoh.Config, key: str, value: str) -> None:
    try:
        conf.insert_json5(key, value)
    except zenoh.ZError as exc:
        reason = _reason(exc)
        if reason == "unknown key":
            raise ValueError(f"{key!r} is not a Zenoh config key (e.g. scouting/multicast/enabled, "
                             f"transport/link/tls/root_ca_certificate)") from None
        raise ValueError(f"{key}: value {value} refused ({reason}); the value is JSON5, strings in quotes") from None


def config_setting(text: str) -> tuple[str, str]:
    """An argparse `type` for --cfg KEY:VALUE, checked against a default Zenoh config at once."""
    try:
        key, value = split_setting(text)
        apply_setting(zenoh.Config(), key, value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return key, value


def zenoh_config(mode: str = "peer", connect=(), listen=(), *, config_file=None, settings=()) -> zenoh.Config:
    """Peer mode with explicit endpoints and no multicast scouting (shared/notes/zenoh.md A1, A7.5), started
    from `config_file` (else $STRIPELINE_ZENOH_CONFIG) and finished with `settings` ((key, JSON5 value) pairs)."""
    for ep in list(connect) + list(listen):
        if "/" not in ep:
            raise ZenohError(f"endpoint {ep!r} needs a protocol, e.g. tcp/127.0.0.1:7447")
    conf = _base_config(config_file)
    try:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if mode == "client" and connect:
            # a client retries its router instead of failing at once when the router starts later
            conf.insert_json5("connect/timeout_ms", "-1")
    except zenoh.ZError as exc:
        raise ZenohError(f"bad Zenoh setting: {_reason(exc)}") from None
    for setting in settings:
        key, value = split_setting(setting) if isinstance(setting, str) else setting
        try:
            apply_setting(conf, key, value)
        except ValueError as exc:
            raise ZenohError(f"--cfg {exc}") from None
    return conf


def _base_config(config_file=None) -> zenoh.Config:
    if config_file:
        try:
            if not os.path.isfile(config_file):
                raise OSError("no such file")
            return zenoh.Config.from_file(str(config_file))
        except (zenoh.ZError, OSError, ValueError) as exc:
            raise ZenohError(f"Zenoh config file {config_file} (-c/--zenoh-config): not a readable Zenoh JSON5 "
                             f"config ({_reason(exc)}); fix the file or give another") from None
    path = os.environ.get(CONFIG_ENV)
    if not path:
        return zenoh.Config()
    try:
        return zenoh.Config.from_file(path)
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise ZenohError(f"{CONFIG_ENV}={path}: not a readable Zenoh JSON5 config ({exc}); fix it or unset "
                         f"{CONFIG_ENV}") from None


def open_session(mode: str = "peer", connect=(), listen=(), *, config_file=None, settings=()) -> zenoh.Session:
    conf = zenoh_config(mode, connect, listen, config_file=config_file, settings=settings)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise ZenohError(f"cannot open a Zenoh session (mode {mode}, listen {list(listen)}, connect {list(connect)}): "
                         f"{exc}; is the port already in use, or the router down?") from None


def open_session_within(timeout: float | None, mode: str = "peer", connect=(), listen=(), *, slow_after: float = 5.0,
                        on_slow=None, **options) -> zenoh.Session | None:
    """`open_session`, waiting at most `timeout` s (None: for ever): a client opens only once its router answers.
    `on_slow()` is called once if it takes more than `slow_after` s. None when the time is up; a session the
    attempt opens after that is closed. A setting that is refused raises ZenohError as open_session does."""
    done = threading.Event()
    lock = threading.Lock()
    result: dict = {}

    def opener():
        try:
            session = open_session(mode, connect, listen, **options)
        except BaseException as exc:        # handed to the caller's thread below
            result["error"] = exc
            done.set()
            return
        with lock:
            late = result.get("abandoned", False)
            result["session"] = session
        done.set()
        if late:
            close_session(session)

    threading.Thread(target=opener, name="zenoh-open", daemon=True).start()
    start = time.monotonic()
    first = slow_after if timeout is None else min(slow_after, timeout)
    if not done.wait(first) and on_slow is not None and (timeout is None or timeout > slow_after):
        on_slow()
    if not done.wait(None if timeout is None else max(0.0, timeout - (time.monotonic() - start))):
        with lock:
            if "session" not in result:
                result["abandoned"] = True
                return None
    if "error" in result:
        raise result["error"]
    return result["session"]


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

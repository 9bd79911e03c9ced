"""Zenoh flags as zenoh's own tools take them: -c/--config FILE and --cfg KEY:VALUE, checked; host watch when nothing answers."""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")

from stripeline.proto.cli import build_parser  # noqa: E402
from stripeline.proto.session import (CONFIG_ENV, ZenohError, add_zenoh_args, close_session,  # noqa: E402
                                      endpoints_from_args, open_session, open_session_within, session_options,
                                      zenoh_config)

PORTS = iter(range(17530, 17540))


def parse(argv, **kw):
    parser = argparse.ArgumentParser(prog="t", exit_on_error=False)
    add_zenoh_args(parser, **kw)
    return parser.parse_args(argv)


def config_of(args):
    return zenoh_config(*endpoints_from_args(args), **session_options(args))


def test_cfg_settings_are_applied_last_and_read_back():
    args = parse(["--cfg", "scouting/multicast/enabled:true",
                  "--cfg", 'transport/link/tls/root_ca_certificate:"ca.pem"',
                  "--cfg", 'metadata:{name: "line 3", where: "hall:B"}'])     # a value may hold a colon
    conf = config_of(args)
    # stripeline turns multicast scouting off; a --cfg given by the operator comes after and wins
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True
    assert json.loads(conf.get_json("transport/link/tls/root_ca_certificate")) == "ca.pem"
    assert json.loads(conf.get_json("metadata")) == {"name": "line 3", "where": "hall:B"}
    assert json.loads(config_of(parse([])).get_json("scouting/multicast/enabled")) is False


def test_a_cfg_setting_reaches_the_session():
    # the listening endpoint is given only by --cfg: a second session reaching it proves it was applied
    ep = f"tcp/127.0.0.1:{next(PORTS)}"
    args = parse(["--cfg", f'listen/endpoints:["{ep}"]'])
    edge = open_session(*endpoints_from_args(args), **session_options(args))
    host = open_session(connect=[ep])
    got = []
    try:
        sub = host.declare_subscriber("test/flags/**", lambda s: got.append(bytes(s.payload.to_bytes())))
        for _ in range(50):
            edge.put("test/flags/x", b"hello")
            if got:
                break
            time.sleep(0.1)
        assert got and got[0] == b"hello"
        sub.undeclare()
    finally:
        close_session(host)
        close_session(edge)


@pytest.mark.parametrize("setting, words", [
    ("bogus/key:1", ["'bogus/key' is not a Zenoh config key"]),
    ('scouting/multicast/enabled:"yes"', ["scouting/multicast/enabled", "expected a boolean"]),
    ("mode:bogus", ["mode", "refused"]),
    ("no-colon", ["is not KEY:VALUE"]),
    ("scouting/multicast/enabled:", ["is not KEY:VALUE"]),
])
def test_bad_cfg_is_a_usage_error_naming_it(setting, words, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser(["host", "watch"]).parse_args(["host", "watch", "--cfg", setting])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument --cfg" in err and all(w in err for w in words), err
    assert "Traceback" not in err and "cargo" not in err and "config.rs" not in err, err


def test_bad_setting_given_in_code_raises_zenoh_error():
    with pytest.raises(ZenohError, match="'nope/x' is not a Zenoh config key"):
        open_session(settings=[("nope/x", "1")])
    with pytest.raises(ZenohError, match="connect/timeout_ms"):
        zenoh_config(settings=["connect/timeout_ms:[1"])


def test_config_file_is_applied_and_wins_over_the_environment(tmp_path, monkeypatch):
    flag_file = tmp_path / "plant.json5"
    flag_file.write_text('// JSON5: comments and unquoted keys\n{ transport: { link: { tls: '
                         '{ root_ca_certificate: "from-flag.pem" } } }, metadata: { site: "flag" } }\n')
    env_file = tmp_path / "env.json5"
    env_file.write_text('{ transport: { link: { tls: { root_ca_certificate: "from-env.pem" } } } }\n')
    monkeypatch.setenv(CONFIG_ENV, str(env_file))
    ca = "transport/link/tls/root_ca_certificate"
    assert json.loads(config_of(parse([])).get_json(ca)) == "from-env.pem"      # the env var still works
    for flag in ("-c", "--config", "--zenoh-config"):
        conf = config_of(parse([flag, str(flag_file)]))
        assert json.loads(conf.get_json(ca)) == "from-flag.pem"
        assert json.loads(conf.get_json("metadata")) == {"site": "flag"}
    # --cfg after the file; mode and endpoints from the flags, as before
    conf = config_of(parse(["-c", str(flag_file), "--cfg", f'{ca}:"cfg.pem"', "-m", "client",
                            "-e", "tcp/127.0.0.1:7447"]))
    assert json.loads(conf.get_json(ca)) == "cfg.pem"
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_bad_config_file_is_refused_by_name_without_traceback(tmp_path):
    broken = tmp_path / "broken.json5"
    broken.write_text('{ mode: "peer", oops }\n')
    for path in (broken, tmp_path / "missing.json5"):
        out = subprocess.run([sys.executable, "-m", "stripeline.proto.cli", "host", "watch", "-c", str(path),
                              "--duration", "1"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 1, out.stderr
        assert str(path) in out.stderr and "not a readable Zenoh JSON5 config" in out.stderr, out.stderr
        assert "Traceback" not in out.stderr


def test_edge_run_keeps_config_for_station_toml():
    args = build_parser(["edge", "run"]).parse_args(["edge", "run", "--config", "station.toml",
                                                      "--zenoh-config", "z.json5", "--cfg", "adminspace/enabled:true"])
    assert args.config == "station.toml"
    assert session_options(args) == {"config_file": "z.json5", "settings": (("adminspace/enabled", "true"),)}
    with pytest.raises(SystemExit):        # no -c beside --config: it would name a different file
        build_parser(["edge", "run"]).parse_args(["edge", "run", "--config", "s.toml", "-c", "z.json5"])


def test_client_open_without_router_is_bounded_and_said():
    ep = f"tcp/127.0.0.1:{next(PORTS)}"      # nothing listens here
    slow = threading.Event()
    assert open_session_within(1.5, "client", [ep], [], slow_after=0.5, on_slow=slow.set) is None
    assert slow.is_set()
    # and one that can open does, with the same call
    router_ep = f"tcp/127.0.0.1:{next(PORTS)}"
    router = open_session("router", listen=[router_ep])
    try:
        client = open_session_within(20, "client", [router_ep], [])
        assert client is not None
        close_session(client)
    finally:
        close_session(router)


def test_host_watch_in_client_mode_with_no_router_stops_and_fails():
    ep = f"tcp/127.0.0.1:{next(PORTS)}"
    out = subprocess.run([sys.executable, "-m", "stripeline.proto.cli", "host", "watch", "-m", "client", "-e", ep,
                          "--duration", "2"], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert out.returncode == 1, (out.stdout, out.stderr)
    assert "nothing answered" in out.stderr and ep in out.stderr, out.stderr


def test_watch_says_when_no_station_answers():
    from stripeline.host.model import HostModel
    from stripeline.host.watch import watch

    session = open_session()                  # a peer alone: no station will ever answer
    model = HostModel(session).start()
    out, err = io.StringIO(), io.StringIO()
    try:
        assert watch(model, 1.0, out, 0.5, quiet_after=0.3, err=err) == 1
    finally:
        model.close()
        close_session(session)
    assert "no station has answered in 0.3 s" in err.getvalue()

"""Zenoh's own locks for a plant network (docs/security.md), on loopback: the router example
docs/zenoh-router-acl.json5 (user/password auth + access control) applied through $STRIPELINE_ZENOH_CONFIG, so a
station cannot publish or command under another station's keys and the dashboard cannot publish parts; and TLS
with a CA and certificate the test makes with openssl, so a client that does not trust it, or plain TCP, gets nowhere."""

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).parents[1] / "station"))
from station_util import TOKEN, edge_publisher, wait_for  # noqa: E402

from stripeline.edge.store import PartStore  # noqa: E402
from stripeline.host.model import HostModel  # noqa: E402
from stripeline.proto.session import CONFIG_ENV, ZenohError, close_session, open_session, zenoh_config  # noqa: E402

EXAMPLE = Path(__file__).parents[2] / "docs" / "zenoh-router-acl.json5"
USERS = {"line1": "line1-pass-0123456789", "line2": "line2-pass-0123456789", "dashboard": "dash-pass-0123456789"}


def _client_config(tmp_path, user, password):
    path = tmp_path / f"{user}.json5"
    path.write_text(json.dumps({"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}))
    path.chmod(0o600)
    return path


def _open(monkeypatch, config, *args, **kw):
    monkeypatch.setenv(CONFIG_ENV, str(config))
    try:
        return open_session(*args, **kw)
    finally:
        monkeypatch.delenv(CONFIG_ENV)


def test_the_access_control_example_keeps_each_peer_to_its_own_keys(tmp_path, monkeypatch):
    users = tmp_path / "zenoh-users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    users.chmod(0o600)
    router_cfg = tmp_path / "router.json5"
    text = EXAMPLE.read_text()
    assert "/etc/stripeline/zenoh-users.txt" in text
    router_cfg.write_text(text.replace("/etc/stripeline/zenoh-users.txt", str(users)))
    ep = "tcp/127.0.0.1:17495"
    router = _open(monkeypatch, router_cfg, "router", listen=[ep])
    sessions = [router]
    stores, closers = [], []
    try:
        def client(user, password=None):
            s = _open(monkeypatch, _client_config(tmp_path, user, password or USERS[user]), "client", connect=[ep])
            sessions.append(s)
            return s

        line1, line2, dash = client("line1"), client("line2"), client("dashboard")
        for name in ("line1", "line2"):
            stores.append(PartStore(tmp_path / f"{name}.sqlite", name))
        pub1 = edge_publisher(line1, "line1", stores[0])
        pub2 = edge_publisher(line2, "line2", stores[1])
        model = HostModel(dash).start()
        closers += [model.close, pub1.close, pub2.close]
        assert wait_for(lambda: pub1.has_subscribers and pub2.has_subscribers, 15), "parts do not reach the dashboard"
        stores[0].add({"class": "flat", "decision": "pass", "max_height_mm": 3.0}, np.full((3, 4), 3.0, np.float32))
        pub1.notify()
        assert wait_for(lambda: "line1" in model.stations and len(model.stations["line1"].parts) == 1, 15)
        assert wait_for(lambda: "line2" in model.stations and model.stations["line2"].online, 15)
        # allowed: the dashboard's command (a query) and the station's reply
        assert model.command("line1", "stop", TOKEN)["ok"] and [c[0] for c in pub1.calls] == ["stop"]
        # denied: line1 publishing a part and a status as line2, and commanding line2 (it has no token
        # either, but the router does not even deliver the query)
        forged = {"id": "x", "station": "line2", "seq": 99, "t": time.time(), "class": "flat", "decision": "fail"}
        line1.put("stripeline/line2/part", json.dumps(forged))
        line1.put("stripeline/line2/status", json.dumps({"station": "line2", "t": time.time(), "running": False}))
        assert list(line1.get("stripeline/line2/cmd/stop", payload=json.dumps({"token": TOKEN}), timeout=2)) == []
        # denied: a dashboard publishing a part (another session: a session hears its own puts locally)
        client("dashboard").put("stripeline/line1/part", json.dumps({**forged, "station": "line1", "seq": 98}))
        # denied: a client with a wrong password does not join at all
        monkeypatch.setenv(CONFIG_ENV, str(_client_config(tmp_path, "line1", "guessed-password-0000")))
        conf = zenoh_config("client", connect=[ep])
        monkeypatch.delenv(CONFIG_ENV)
        conf.insert_json5("connect/timeout_ms", "2000")
        with pytest.raises(zenoh.ZError):
            sessions.append(zenoh.open(conf))
        # what was allowed still flows after the denied ones (so their absence is not a delay)
        stores[1].add({"class": "steep", "decision": "pass", "max_height_mm": 5.0}, np.full((3, 4), 5.0, np.float32))
        pub2.notify()
        assert wait_for(lambda: len(model.stations["line2"].parts) == 1, 15)
        time.sleep(1.0)
        assert [p["seq"] for p in model.stations["line2"].parts] == [1]
        assert [p["seq"] for p in model.stations["line1"].parts] == [1]
        assert model.stations["line2"].last_status.get("running") is not False
        assert pub2.calls == []
        assert sum(model.refused.values()) == 0        # nothing forged reached the host to be refused
    finally:
        for closer in closers:
            closer()
        for s in reversed(sessions):
            close_session(s)
        for st in stores:
            st.close()


def test_a_broken_zenoh_config_file_is_a_clear_error(tmp_path, monkeypatch):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ access_control: { enabled: tru")
    monkeypatch.setenv(CONFIG_ENV, str(bad))
    with pytest.raises(ZenohError, match=CONFIG_ENV):
        open_session("peer")
    monkeypatch.setenv(CONFIG_ENV, str(tmp_path / "missing.json5"))
    with pytest.raises(ZenohError, match="not a readable"):
        open_session("peer")


def _certificates(tmp_path):
    """A CA and a server certificate for localhost signed by it (a CA certificate itself is refused by rustls)."""
    run = lambda *a: subprocess.run(["openssl", *a], check=True, capture_output=True, timeout=60)  # noqa: E731
    ca, ca_key = tmp_path / "ca.pem", tmp_path / "ca.key"
    cert, key, csr, ext = tmp_path / "cert.pem", tmp_path / "key.pem", tmp_path / "srv.csr", tmp_path / "ext.cnf"
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=stripeline test CA",
        "-keyout", str(ca_key), "-out", str(ca))
    run("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=localhost", "-keyout", str(key), "-out", str(csr))
    ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                   "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n")
    run("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key), "-CAcreateserial", "-days", "1",
        "-extfile", str(ext), "-out", str(cert))
    key.chmod(0o600)
    return ca, cert, key


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed")
def test_zenoh_over_tls_with_a_plant_ca(tmp_path, monkeypatch):
    ca, cert, key = _certificates(tmp_path)
    router_cfg = tmp_path / "router-tls.json5"
    router_cfg.write_text(json.dumps({"transport": {"link": {"tls": {
        "listen_private_key": str(key), "listen_certificate": str(cert)}}}}))
    trusting = tmp_path / "client-tls.json5"
    trusting.write_text(json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(ca)}}}}))
    ep = "tls/localhost:17496"
    router = _open(monkeypatch, router_cfg, "router", listen=[ep])
    sessions = [router]
    try:
        got = []
        sub = router.declare_subscriber("stripeline/**", lambda s: got.append(s.payload.to_string()))
        good = _open(monkeypatch, trusting, "peer", connect=[ep])
        sessions.append(good)
        # no CA given: the system's CAs do not know the plant's; plain TCP to the TLS port: no handshake
        untrusting = open_session("peer", connect=[ep])
        plain = open_session("peer", connect=["tcp/localhost:17496"])
        sessions += [untrusting, plain]
        pub = good.declare_publisher("stripeline/tls1/status")
        assert wait_for(lambda: pub.matching_status.matching, 10)
        pub.put("over tls")
        for s in (untrusting, plain):
            s.put("stripeline/tls1/status", "should not arrive")
        assert wait_for(lambda: got == ["over tls"], 10)
        time.sleep(0.5)
        assert got == ["over tls"]
        sub.undeclare()
    finally:
        for s in reversed(sessions):
            close_session(s)

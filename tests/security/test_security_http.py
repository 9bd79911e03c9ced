"""The dashboard's HTTP side as an attacker meets it (issue 12 items 1-2): one station per command, Origin, CSRF,
Host (DNS rebinding), bad bodies, rate limits, security headers, and no serving beyond loopback unasked."""

import http.client
import json
import re
import shutil
import ssl
import subprocess
from importlib import resources
from pathlib import Path

import pytest

from stripeline.host.guard import ExposureError, WebOptions, exposure
from stripeline.host.web import WebServerThread
from stripeline.proto.cli import main

GOOD = "a-good-token-0123456789"
HOST = "127.0.0.1"
JSON_HEADERS = {"Content-Type": "application/json", "X-Stripeline-Request": "dashboard"}


class FakeModel:
    """What the web server needs of a HostModel; commands are recorded, a token other than GOOD is refused."""

    def __init__(self):
        self.listeners, self.stations, self.calls = [], {}, []

    def snapshot(self):
        return {"stations": [], "refused": {}, "last_refusal": ""}

    def command(self, station, name, token="", *, extra=None):
        self.calls.append((station, name, token, extra))
        if token != GOOD:
            return {"ok": False, "auth_failed": True, "error": "refused: wrong token"}
        return {"ok": True, "command": name}


@pytest.fixture
def server(request):
    port = request.param if hasattr(request, "param") else 18501
    model = FakeModel()
    web = WebServerThread(model, HOST, port, options=WebOptions(command_burst=100, command_rate=100.0,
                                                                 auth_failure_burst=100, auth_failure_rate=100.0))
    try:
        yield model, port
    finally:
        web.close()


def call(port, method, path, body=b"", headers=None, host=None, scheme="http", context=None):
    conn = (http.client.HTTPSConnection(HOST, port, timeout=10, context=context) if scheme == "https"
            else http.client.HTTPConnection(HOST, port, timeout=10))
    try:
        hdrs = {"Host": host or f"{HOST}:{port}", **(headers or {})}
        conn.request(method, path, body=body, headers=hdrs)
        r = conn.getresponse()
        data = r.read()
        return r.status, dict(r.getheaders()), data
    finally:
        conn.close()


def post(port, path, obj=None, raw=None, headers=JSON_HEADERS, **kw):
    body = raw if raw is not None else json.dumps(obj or {"token": GOOD}).encode()
    return call(port, "POST", path, body, headers, **kw)


@pytest.mark.parametrize("station", ["%2A", "*", "**", "%24%2A", "$*", "a%2Fb", "line-%2A", "%20"])
def test_a_command_goes_to_one_valid_station_only(server, station):
    model, port = server
    status, _, body = post(port, f"/api/{station}/cmd/stop")
    assert status == 400, body
    assert "one station" in json.loads(body)["error"]
    assert model.calls == []
    assert post(port, "/api/line1/cmd/stop")[0] == 200
    assert [c[:2] for c in model.calls] == [("line1", "stop")]


def test_a_cross_site_or_simple_post_is_refused(server):
    model, port = server
    path = "/api/line1/cmd/stop"
    # a foreign page's fetch/form: its Origin is not ours
    status, _, body = post(port, path, headers={**JSON_HEADERS, "Origin": "http://evil.example"})
    assert status == 403 and "own page" in json.loads(body)["error"]
    # a text/plain POST (what a cross-site form or no-preflight fetch can send), with or without Origin
    for headers in ({"Content-Type": "text/plain", "Origin": "http://evil.example"}, {"Content-Type": "text/plain"},
                    {"Content-Type": "application/x-www-form-urlencoded"},
                    {"Content-Type": "application/json"}):          # JSON but without the dashboard's header
        status, _, body = post(port, path, headers=headers)
        assert status == 403, headers
    assert model.calls == []
    # the page itself: same Origin, JSON, the header
    status, _, _ = post(port, path, headers={**JSON_HEADERS, "Origin": f"http://{HOST}:{port}"})
    assert status == 200 and len(model.calls) == 1
    # the same page reached as localhost
    status, _, _ = post(port, path, headers={**JSON_HEADERS, "Origin": f"http://localhost:{port}"},
                        host=f"localhost:{port}")
    assert status == 200 and len(model.calls) == 2


def test_a_foreign_host_header_is_refused(server):
    """DNS rebinding: evil.example resolves to 127.0.0.1; the browser then sends Host: evil.example."""
    model, port = server
    for path in ("/", "/api/state", "/events", "/dashboard.js"):
        status, _, body = call(port, "GET", path, host=f"evil.example:{port}")
        assert status == 421, path
        assert "Host" in json.loads(body)["error"]
    assert post(port, "/api/line1/cmd/stop", host=f"evil.example:{port}")[0] == 421
    assert model.calls == []
    for host in (f"{HOST}:{port}", f"localhost:{port}", "localhost"):
        assert call(port, "GET", "/api/state", host=host)[0] == 200, host
    assert json.loads(call(port, "GET", "/api/state")[2])["web_refused"]["host"] == 5


@pytest.mark.parametrize("raw", [b"\xff\xfe\x00{", b'{"station": "x", "token": "t"}', b'{"self": 1, "token": "t"}',
                                 b'{"name": "x"}', b"[1, 2]", b'{"token": 5}', b"not json", b"[" * 5000 + b"]" * 5000,
                                 b'{"token": "' + b"x" * 2000 + b'"}'])
def test_a_bad_body_is_a_clean_400(server, raw):
    model, port = server
    status, headers, body = post(port, "/api/line1/cmd/stop", raw=raw)
    assert status == 400, body
    assert headers["Content-Type"].startswith("application/json")
    assert json.loads(body)["ok"] is False
    assert model.calls == []


def test_unknown_command_and_huge_body_are_refused(server):
    model, port = server
    assert post(port, "/api/line1/cmd/format-disk")[0] == 404
    assert post(port, "/api/line1/cmd/stop", raw=b'{"token": "' + b"x" * 100_000 + b'"}')[0] == 413
    assert model.calls == []


def test_commands_and_auth_failures_are_rate_limited():
    model, port = FakeModel(), 18502
    web = WebServerThread(model, HOST, port, options=WebOptions(command_rate=0.01, command_burst=4,
                                                                 auth_failure_rate=0.01, auth_failure_burst=3))
    try:
        path = "/api/line1/cmd/stop"
        statuses = [post(port, path, {"token": "wrong-token-wrong-token"})[0] for _ in range(6)]
        # 3 wrong tokens answered (403), then the client is held off (429) even with the right token
        assert statuses == [403, 403, 403, 429, 429, 429]
        status, headers, body = post(port, path)
        assert status == 429 and int(headers["Retry-After"]) >= 1 and "too many" in json.loads(body)["error"]
        assert len(model.calls) == 3
    finally:
        web.close()
    model, port = FakeModel(), 18503
    web = WebServerThread(model, HOST, port, options=WebOptions(command_rate=0.01, command_burst=4))
    try:
        statuses = [post(port, "/api/line1/cmd/start")[0] for _ in range(7)]
        assert statuses == [200] * 4 + [429] * 3
        assert len(model.calls) == 4
    finally:
        web.close()


def test_every_response_carries_the_security_headers_and_the_page_no_inline_script(server):
    model, port = server
    for path in ("/", "/api/state", "/dashboard.js", "/nope"):
        _, headers, _ = call(port, "GET", path)
        csp = headers["Content-Security-Policy"]
        assert "default-src 'self'" in csp and "frame-ancestors 'none'" in csp and "unsafe-inline" not in csp
        assert headers["X-Content-Type-Options"] == "nosniff"
    status, headers, page = call(port, "GET", "/")
    page = page.decode()
    assert status == 200
    scripts = re.findall(r"<script([^>]*)>(.*?)</script>", page, re.S)
    assert scripts and all('src="' in attrs and not body.strip() for attrs, body in scripts)
    assert "<style" not in page and " style=" not in page and " on" not in re.sub(r"<!--.*?-->", "", page).lower().replace(
        " one ", "")
    status, headers, js = call(port, "GET", "/dashboard.js")
    assert status == 200 and headers["Content-Type"].startswith("application/javascript") and b"textContent" in js


def test_no_html_from_data_anywhere_in_the_host():
    """The page builds every element with the DOM and fills it with textContent; nothing is parsed as HTML."""
    folder = Path(resources.files("stripeline.host"))
    for f in [*folder.glob("*.js"), *folder.glob("*.html"), *folder.glob("*.py")]:
        text = f.read_text()
        for sink in ("innerHTML", "outerHTML", "insertAdjacentHTML", "document.write", "eval(", "new Function"):
            assert sink not in text, f"{f.name} uses {sink}"


def test_serving_beyond_loopback_needs_expose_and_tls_or_plaintext(tmp_path, capsys):
    for host in ("0.0.0.0", "::", "192.168.1.20", "plant-pc"):
        with pytest.raises(ExposureError, match="--expose"):
            exposure(host, 8080, WebOptions())
        with pytest.raises(ExposureError, match="--tls-cert"):
            exposure(host, 8080, WebOptions(expose=True))
        tls, warning = exposure(host, 8080, WebOptions(expose=True, plaintext=True))
        assert tls is None and "PLAIN TEXT" in warning and "parts" in warning and "start/stop" in warning
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.2"):
        assert exposure(host, 8080, WebOptions()) == (None, None)
    # the command refuses before it opens anything, and says what to do
    assert main(["host", "web", "--host", "0.0.0.0", "--port", "18504", "-e", "tcp/127.0.0.1:1"]) == 1
    err = capsys.readouterr().err
    assert "refusing to serve on 0.0.0.0" in err and "--expose" in err
    with pytest.raises(ExposureError, match="go together"):
        exposure("127.0.0.1", 8080, WebOptions(tls_cert=str(tmp_path / "c.pem")))


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed")
def test_tls_with_a_self_signed_certificate(tmp_path):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=localhost",
                    "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True, timeout=60)
    tls, warning = exposure("0.0.0.0", 443, WebOptions(expose=True, tls_cert=str(cert), tls_key=str(key)))
    assert tls is not None and "TLS" in warning and "PLAIN" not in warning
    model, port = FakeModel(), 18505
    web = WebServerThread(model, HOST, port, options=WebOptions(tls_cert=str(cert), tls_key=str(key)))
    try:
        assert web.url.startswith("https://")
        ctx = ssl.create_default_context(cafile=str(cert))
        status, headers, body = call(port, "GET", "/api/state", scheme="https", context=ctx)
        assert status == 200 and json.loads(body)["stations"] == []
        status, _, _ = post(port, "/api/line1/cmd/stop", scheme="https", context=ctx,
                            headers={**JSON_HEADERS, "Origin": f"https://{HOST}:{port}"})
        assert status == 200
        with pytest.raises(ssl.SSLError):     # a client that does not trust the certificate does not connect
            call(port, "GET", "/", scheme="https", context=ssl.create_default_context())
    finally:
        web.close()


def test_the_web_commands_settings_are_checked(tmp_path, capsys):
    for flag, value in (("--command-rate", "nan"), ("--command-rate", "0"), ("--command-burst", "0"),
                        ("--auth-failures-per-min", "-1"), ("--command-burst", "1e3")):
        with pytest.raises(SystemExit):
            main(["host", "web", flag, value])
        assert flag in capsys.readouterr().err
    keys = tmp_path / "keys.toml"
    keys.write_text('[keys]\nline1 = "00"\n')
    keys.chmod(0o600)
    assert main(["host", "watch", "--keys", str(keys), "--duration", "1", "-e", "tcp/127.0.0.1:1"]) == 1
    assert "16 needed" in capsys.readouterr().err
    keys.chmod(0o644)
    assert main(["host", "web", "--keys", str(keys), "--port", "18506", "-e", "tcp/127.0.0.1:1"]) == 1
    assert "chmod 600" in capsys.readouterr().err


def test_too_many_open_pages_get_503(monkeypatch):
    import stripeline.host.web as web_module

    monkeypatch.setattr(web_module, "MAX_EVENT_CLIENTS", 2)
    model, port = FakeModel(), 18507
    web = WebServerThread(model, HOST, port)
    conns = []
    try:
        for _ in range(2):
            conn = http.client.HTTPConnection(HOST, port, timeout=10)
            conn.request("GET", "/events", headers={"Host": f"{HOST}:{port}"})
            r = conn.getresponse()
            assert r.status == 200 and r.readline().startswith(b"event: state")
            conns.append(conn)
        status, headers, _ = call(port, "GET", "/events")
        assert status == 503 and headers["Retry-After"]
    finally:
        for conn in conns:
            conn.close()
        web.close()

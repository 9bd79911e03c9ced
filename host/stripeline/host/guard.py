"""The dashboard's web rules in one place: where it may bind, which Host and Origin it answers, its response headers."""

from __future__ import annotations

import ipaddress
import socket
import ssl
from dataclasses import dataclass
from urllib.parse import urlsplit

from stripeline.proto.errors import StripelineError

# Scripts, styles and images from the dashboard itself only: no inline script or style, nothing framed,
# no form posting anywhere (docs/security.md).
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self'; connect-src 'self'; "
       "object-src 'none'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Cross-Origin-Resource-Policy": "same-origin",
}
# A command must carry this header with JSON: a cross-site form or a "simple" fetch cannot send either
# without a CORS preflight, which this server never grants.
CSRF_HEADER = "X-Stripeline-Request"
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


class ExposureError(StripelineError):
    """The dashboard was asked to serve beyond this machine without saying how (TLS or --plaintext)."""


@dataclass(frozen=True)
class WebOptions:
    """How `stripeline host web` serves; the defaults are the safe ones (loopback, no TLS needed there).

    expose: allow binding beyond loopback; then `tls_cert`+`tls_key` or `plaintext` must be given too.
    allow_hosts: further names the browser may use in the Host header (the machine's own names when exposed).
    command_rate / command_burst: commands per second per client, and how many may come at once (else 429).
    auth_failure_rate / auth_failure_burst: refused tokens (and refused Origin/CSRF checks) per second per
    client before that client's commands get 429 (6 a minute, 5 at once).
    """

    expose: bool = False
    tls_cert: str | None = None
    tls_key: str | None = None
    plaintext: bool = False
    allow_hosts: tuple[str, ...] = ()
    command_rate: float = 2.0
    command_burst: int = 10
    auth_failure_rate: float = 0.1
    auth_failure_burst: int = 5


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def exposure(host: str, port: int, opts: WebOptions) -> tuple[ssl.SSLContext | None, str | None]:
    """(TLS context or None, a warning to print or None) for serving on host:port, or ExposureError."""
    if (opts.tls_cert is None) != (opts.tls_key is None):
        raise ExposureError("--tls-cert and --tls-key go together: give both (PEM files) or neither")
    tls = None
    if opts.tls_cert is not None:
        tls = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
        try:
            tls.load_cert_chain(opts.tls_cert, opts.tls_key)
        except (OSError, ssl.SSLError) as exc:
            raise ExposureError(f"cannot load the TLS certificate {opts.tls_cert} / key {opts.tls_key}: {exc}") from None
    if is_loopback(host):
        return tls, None
    what = (f"the dashboard on {host}:{port} is reachable beyond this machine: anyone who can reach it sees every "
            f"station's parts, status and height maps, and can send start/stop/recipe to a station whose token they have")
    if not opts.expose:
        raise ExposureError(f"refusing to serve on {host}: {what}. Serve on 127.0.0.1 (the default) and reach it "
                            f"through an SSH tunnel, or pass --expose with --tls-cert/--tls-key (or --expose "
                            f"--plaintext to accept tokens crossing the network unencrypted)")
    if tls is None and not opts.plaintext:
        raise ExposureError(f"--expose on {host} needs --tls-cert and --tls-key, or --plaintext to say that tokens "
                            f"typed into the page will cross the network unencrypted")
    if tls is None:
        return None, f"WARNING: {what}; it is served in PLAIN TEXT, so tokens typed into the page cross the network unencrypted"
    return tls, f"WARNING: {what} (over TLS)"


def allowed_hosts(host: str, opts: WebOptions) -> frozenset[str]:
    """Names the Host header may carry: loopback, the bound address, the machine's names when exposed, --allow-host.
    Anything else is a DNS-rebinding page (a foreign name pointed at this address) and is refused."""
    names = set(LOOPBACK_NAMES) | {h.lower().strip("[]") for h in opts.allow_hosts}
    if host not in ("", "0.0.0.0", "::"):
        names.add(host.lower().strip("[]"))
    if opts.expose:
        names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
    return frozenset(names)


def host_name(header: str | None) -> str | None:
    """The host name in a Host (or Origin's authority) header, lower case, without port; None when unparsable."""
    if not header:
        return None
    try:
        parts = urlsplit(f"http://{header}")
        parts.port                      # raises on a port that is not a number
    except ValueError:
        return None
    if parts.username is not None or parts.path or parts.query or parts.fragment:
        return None
    return parts.hostname or None


def same_origin(origin: str, scheme: str, host_header: str) -> bool:
    """Whether an Origin header names this very server (scheme, host and port as the browser reached it)."""
    try:
        o, us = urlsplit(origin), urlsplit(f"{scheme}://{host_header}")
        return (o.scheme, o.hostname, o.port or _PORTS.get(o.scheme)) == \
            (us.scheme, us.hostname, us.port or _PORTS.get(us.scheme)) and o.hostname is not None
    except ValueError:
        return False


_PORTS = {"http": 80, "https": 443}

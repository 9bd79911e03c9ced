"""Signatures on what a station publishes (parts, status, height maps): HMAC-SHA256 with a key the station
shares with its hosts, over the message's canonical JSON; and reading such secrets from private files."""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
import tomllib
from pathlib import Path

from .errors import StripelineError
from .keys import check_station_id

SIG_FIELD = "sig"                # the message field that carries the signature
SCHEME = "hmac-sha256:"          # its prefix, so a later scheme can be told apart
MIN_KEY_BYTES = 16               # 128 bits; `openssl rand -hex 32` gives 32 bytes


class SecretError(StripelineError):
    """A key or token file is missing, malformed, or readable by others; the message says what to do."""


def canonical(obj: dict) -> bytes:
    """The bytes that are signed: the message's JSON without its signature, keys sorted, no spaces."""
    return json.dumps({k: v for k, v in obj.items() if k != SIG_FIELD}, sort_keys=True,
                      separators=(",", ":")).encode()


def signature(obj: dict, key: bytes, blob: bytes = b"") -> str:
    """The signature of a message (and of a binary payload it describes, e.g. a height map's cells)."""
    mac = hmac.new(key, canonical(obj), hashlib.sha256)
    if blob:
        mac.update(b"\0" + hashlib.sha256(blob).digest())
    return SCHEME + mac.hexdigest()


def signed(obj: dict, key: bytes | None, blob: bytes = b"") -> dict:
    """The message as it goes out: as given with no key, else with its `sig` field. The message is taken
    through JSON first so that what is signed is exactly what a receiver parses."""
    if key is None:
        return obj
    plain = json.loads(json.dumps({k: v for k, v in obj.items() if k != SIG_FIELD}))
    plain[SIG_FIELD] = signature(plain, key, blob)
    return plain


def verify(obj: dict, key: bytes, blob: bytes = b"") -> str | None:
    """None when `obj` carries a good signature by `key`, else why not ("unsigned" or "forged")."""
    sig = obj.get(SIG_FIELD)
    if not isinstance(sig, str) or not sig:
        return "unsigned"
    if not hmac.compare_digest(sig.encode(), signature(obj, key, blob).encode()):
        return "forged"
    return None


def parse_key(text, where: str) -> bytes:
    """A signing key as written in a file: hex, at least MIN_KEY_BYTES bytes."""
    if not isinstance(text, str):
        raise SecretError(f"{where}: a signing key must be hex text (e.g. from `openssl rand -hex 32`)")
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise SecretError(f"{where}: the signing key is not hex text; make one with `openssl rand -hex 32`") from None
    if len(key) < MIN_KEY_BYTES:
        raise SecretError(f"{where}: the signing key is {len(key)} bytes, under the {MIN_KEY_BYTES} needed; "
                          f"make one with `openssl rand -hex 32`")
    return key


def private_file_problem(path: Path) -> str | None:
    """None when only its owner can read `path` (POSIX mode without group/other bits), else what to run."""
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        return f"{path} cannot be read ({exc.strerror})"
    if os.name == "posix" and mode & (stat.S_IRWXG | stat.S_IRWXO):
        return (f"{path} holds a secret but is readable by others (mode {stat.S_IMODE(mode):04o}); "
                f"run `chmod 600 {path}`")
    return None


def read_private(path, what: str) -> str:
    """The text of a secret file (a token, a key) that only its owner may read."""
    path = Path(path)
    problem = private_file_problem(path)
    if problem is not None:
        raise SecretError(f"{what}: {problem}")
    try:
        return path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise SecretError(f"{what}: cannot read {path} ({exc})") from None


def load_keys(path) -> dict[str, bytes]:
    """A host's keys file (TOML, mode 0600): `[keys]` then one `station = "hex"` per station it checks."""
    text = read_private(path, "keys file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SecretError(f"keys file {path}: not TOML ({exc}); write [keys] then station = \"hex\" lines") from None
    table = data.get("keys")
    if not isinstance(table, dict) or not table:
        raise SecretError(f"keys file {path}: needs a [keys] table with one station = \"hex\" line per station")
    keys = {}
    for station, value in table.items():
        try:
            check_station_id(station)
        except StripelineError as exc:
            raise SecretError(f"keys file {path}: {exc}") from None
        keys[station] = parse_key(value, f"keys file {path}, station {station!r}")
    return keys

"""The station's secrets policy, its one home: the command token (strength, placeholder, private file) and the
signing key, read from station.toml's [zenoh] table or from files beside it (docs/security.md)."""

from __future__ import annotations

import hmac
from pathlib import Path

from stripeline.proto.signing import SecretError, parse_key, private_file_problem, read_private

PLACEHOLDERS = ("change-me-to-a-long-secret",)    # examples/station.toml's; never a real station's token
MIN_TOKEN_LENGTH = 16                            # default of [zenoh] min_token_length
MIN_TOKEN_FLOOR = 8                              # the setting cannot go under this
MAX_TOKEN_LENGTH = 1024


def check_token(token, *, min_length: int = MIN_TOKEN_LENGTH, where: str = "station config") -> str:
    """The token if it is fit to guard a station's commands, else SecretError saying why and what to do."""
    if not isinstance(token, str) or not token:
        raise SecretError(f"{where}: 'zenoh.token' (or 'zenoh.token_file') is missing; commands need a token: "
                          f"make one with `openssl rand -hex 16`")
    if any(hmac.compare_digest(token.encode(), p.encode()) for p in PLACEHOLDERS):
        raise SecretError(f"{where}: 'zenoh.token' is the example's placeholder {token!r}; anyone who has read "
                          f"the example knows it: make one with `openssl rand -hex 16`")
    if len(token) < min_length:
        raise SecretError(f"{where}: 'zenoh.token' is {len(token)} characters, under the {min_length} needed "
                          f"('zenoh.min_token_length'); make one with `openssl rand -hex 16`")
    if len(token) > MAX_TOKEN_LENGTH or not token.isprintable():
        raise SecretError(f"{where}: 'zenoh.token' must be printable text of at most {MAX_TOKEN_LENGTH} characters")
    return token


def station_secrets(zen: dict, path: Path | None, where: str) -> tuple[str, bytes | None]:
    """(token, signing key or None) from station.toml's [zenoh] table.

    `token` / `key` inline need the station.toml itself private (mode 0600); `token_file` / `key_file` name
    private files (relative to the station.toml). `min_token_length` (default 16, at least 8) sets the strength.
    """
    min_length = zen.get("min_token_length", MIN_TOKEN_LENGTH)
    if not isinstance(min_length, int) or isinstance(min_length, bool) or min_length < MIN_TOKEN_FLOOR:
        raise SecretError(f"{where}: 'zenoh.min_token_length' must be a whole number >= {MIN_TOKEN_FLOOR}, "
                          f"got {min_length!r}")
    base = path.parent if path is not None else Path.cwd()
    inline = [name for name in ("token", "key") if name in zen]
    if inline and path is not None:
        problem = private_file_problem(path)
        if problem is not None:
            raise SecretError(f"{where}: holds zenoh.{inline[0]}: {problem} (or move it to "
                              f"zenoh.{inline[0]}_file, a private file)")
    token = _one(zen, "token", base, where)
    key_text = _one(zen, "key", base, where)
    token = check_token(token, min_length=min_length, where=where)
    key = None if key_text is None else parse_key(key_text, f"{where}: 'zenoh.key'")
    return token, key


def _one(zen: dict, name: str, base: Path, where: str):
    if name in zen and f"{name}_file" in zen:
        raise SecretError(f"{where}: give 'zenoh.{name}' or 'zenoh.{name}_file', not both")
    if f"{name}_file" in zen:
        file = zen[f"{name}_file"]
        if not isinstance(file, str) or not file:
            raise SecretError(f"{where}: 'zenoh.{name}_file' must be a path, got {file!r}")
        file = Path(file) if Path(file).is_absolute() else base / file
        return read_private(file, f"{where}: 'zenoh.{name}_file'")
    return zen.get(name)

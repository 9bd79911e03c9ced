"""Reading the TOML and JSON files a station is set up by: their data, or the caller's error naming the file.

Every message starts with the path and says what is wrong: not there (then the caller's hint: where to
get one), not readable, or not valid TOML / JSON (with the parser's line and column).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path


def read_toml(path, error: type[Exception], what: str, hint: str = "") -> dict:
    """The TOML table in `path`; `error` (a StripelineError type) for a missing, unreadable or invalid file."""
    path = Path(path)
    text = _read_text(path, error, what, hint)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not a readable {what} (not valid TOML: {exc})") from None


def read_json(path, error: type[Exception], what: str, hint: str = ""):
    """The JSON value in `path`; `error` (a StripelineError type) for a missing, unreadable or invalid file."""
    path = Path(path)
    text = _read_text(path, error, what, hint)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not a readable {what} (not valid JSON: line {exc.lineno}, column {exc.colno}: "
                    f"{exc.msg})") from None


def _read_text(path: Path, error: type[Exception], what: str, hint: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: {what} not found" + (f"; {hint}" if hint else "")) from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a readable {what} (not UTF-8 text at byte {exc.start})") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror})") from None

"""Reading and writing the TOML and JSON files a station is set up by: their data, or the caller's error naming the file.

Every message starts with the path and says what is wrong: not there (then the caller's hint: where to
get one), a folder where a file is expected (or a file where a folder is), too big, not readable, or not
valid TOML / JSON (with the parser's line and column).
"""

from __future__ import annotations

import json
import os
import tempfile
import tomllib
from pathlib import Path

# A station's set-up files are kilobytes (a recording's truth file some megabytes); anything far
# bigger is not one of them, and reading it whole would be the allocation an attacker asks for.
MAX_FILE_BYTES = 64 * 1024 * 1024


def read_toml(path, error: type[Exception], what: str, hint: str = "", *, max_bytes: int = MAX_FILE_BYTES,
              schema: str | None = None) -> dict:
    """The TOML table in `path`; `error` (a StripelineError type) for a missing, unreadable or invalid file,
    or (with `schema`, a name in edge/schema.py) one that does not fit the schema: key, file and line named."""
    path = Path(path)
    text = _read_text(path, error, what, hint, max_bytes)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not a readable {what} (not valid TOML: {exc})") from None
    except RecursionError:
        raise error(f"{path}: not a readable {what} (nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer literal of more digits than Python converts
        raise error(f"{path}: not a readable {what} ({str(exc)[:120]})") from None
    _check(data, schema, path, text, error, "toml")
    return data


def read_json(path, error: type[Exception], what: str, hint: str = "", *, max_bytes: int = MAX_FILE_BYTES,
              schema: str | None = None):
    """The JSON value in `path`; `error` (a StripelineError type) for a missing, unreadable or invalid file,
    or (with `schema`, a name in edge/schema.py) one that does not fit the schema: key, file and line named."""
    path = Path(path)
    text = _read_text(path, error, what, hint, max_bytes)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not a readable {what} (not valid JSON: line {exc.lineno}, column {exc.colno}: "
                    f"{exc.msg})") from None
    except RecursionError:
        raise error(f"{path}: not a readable {what} (nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer literal of more digits than Python converts
        raise error(f"{path}: not a readable {what} ({str(exc)[:120]})") from None
    _check(data, schema, path, text, error, "json")
    return data


def _check(data, schema: str | None, path: Path, text: str, error: type[Exception], fmt: str) -> None:
    if schema is not None:
        from .schema import check     # (jsonschema is imported only by what reads a checked file)
        check(data, schema, where=str(path), text=text, error=error, fmt=fmt)


def writable_file(path, error: type[Exception], what: str) -> Path:
    """`path` checked as a place to write a file, before any work: not a folder, its folder there."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: is a folder; give a file name for the {what} (e.g. {path / 'calibration.json'})")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise error(f"{path}: {parent} is not a folder; give a path inside a folder for the {what}")
    if not parent.exists():
        raise error(f"{path}: the folder {parent} does not exist; create it first or write the {what} elsewhere")
    return path


def write_text(path, text: str, error: type[Exception], what: str) -> None:
    """Write `text` to `path` whole or not at all (a temporary file renamed over it), or raise `error` saying why."""
    path = writable_file(path, error, what)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:
        raise error(f"{path}: cannot write the {what} ({exc.strerror or exc})") from None


def _read_text(path: Path, error: type[Exception], what: str, hint: str, max_bytes: int) -> str:
    try:
        if path.is_dir():
            raise error(f"{path}: is a folder; give the {what} itself" + (f" ({hint})" if hint else ""))
        size = path.stat().st_size
        if size > max_bytes:
            raise error(f"{path}: {size} bytes is too big for a {what} (at most {max_bytes}); is it the right file?")
        with path.open("rb") as f:
            data = f.read(max_bytes + 1)  # the file may grow between stat and read
        if len(data) > max_bytes:
            raise error(f"{path}: too big for a {what} (more than {max_bytes} bytes); is it the right file?")
        return data.decode("utf-8")
    except FileNotFoundError:
        raise error(f"{path}: {what} not found" + (f"; {hint}" if hint else "")) from None
    except NotADirectoryError:
        raise error(f"{path}: a part of this path is a file, not a folder; check the {what}'s path") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a readable {what} (not UTF-8 text at byte {exc.start})") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror})") from None

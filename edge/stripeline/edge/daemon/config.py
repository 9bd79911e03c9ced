"""station.toml: the edge daemon's settings, checked strictly on load: an unknown key or a value of the
wrong type, range or finiteness is refused with the file, the line and the key at fault."""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import StripelineError
from ..files import read_toml
from ..store import StoreLimits
from stripeline.proto.keys import check_station_id
from stripeline.proto.signing import SecretError

from .alarms import AlarmLimits
from .secrets import station_secrets


class ConfigError(StripelineError):
    """station.toml is missing, unreadable or has a bad value; the message names the key."""


CAMERA_SOURCES = ("device", "recording", "renderer", "stream")


@dataclass
class StationConfig:
    station: str
    mcu_url: str
    camera: dict
    calibration: Path | None
    recipe: Path | None
    store: Path
    token: str
    zenoh_mode: str = "peer"
    listen: list = field(default_factory=list)
    connect: list = field(default_factory=list)
    zenoh_options: dict = field(default_factory=dict)   # open_session's config_file/settings (the CLI flags)
    trigger_interval: int = 4          # encoder counts between camera triggers
    reject_offset: int = 0             # encoder counts from the laser line to the diverter
    gate_to_laser: int = 0             # encoder counts from the entry gate's beam to the laser line
    padding: int = 0                   # counts added each side of a gate window before cutting
    heartbeat_s: float = 0.1
    auto_recover: bool = True          # restart the belt after a heartbeat fault once the link is healthy again
    duty: int = 128                    # motor PWM duty 1..255 when started
    autostart: bool = True             # start the belt when the daemon starts (else wait for cmd/start)
    queue_frames: int = 64
    # the nice value of the processing thread, the MCU link's reader and the part flusher (0: the daemon's own).
    # Below 0 a part's path (its trigger report, the per-frame path and its cut, its publication) goes before the
    # board's best-effort work; it needs CAP_SYS_NICE (root, or LimitNICE= in a systemd unit)
    processing_nice: int = 0
    height_threshold_mm: float = 0.5
    max_part_mm: float = 500.0         # the longest part along the belt: a longer window is a blocked gate
    store_limits: StoreLimits = StoreLimits()   # [store] retention and budget (docs/station.md)
    alarms: AlarmLimits = AlarmLimits()         # [alarms] the health rules' thresholds (docs/station.md)
    colour: dict | None = None         # [colour] the colour head (issue 14; docs/station.md), None: none fitted
    key: bytes | None = field(default=None, repr=False)   # signs parts and status (daemon/secrets.py)
    source: Path | None = None         # the file it came from (relative paths resolve against its folder)
    raw: dict = field(default_factory=dict)

    def public(self) -> dict:
        """What the `config` queryable answers: everything but the token."""
        out = {k: (str(v) if isinstance(v, Path) else v) for k, v in self.__dict__.items()
               if k not in ("token", "key", "raw", "source")}
        out["store_limits"] = dataclasses.asdict(self.store_limits)
        out["alarms"] = dataclasses.asdict(self.alarms)
        return out

    @classmethod
    def load(cls, path) -> "StationConfig":
        path = Path(path)
        data = read_toml(path, ConfigError, "station config", "see examples/station.toml")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            text = None
        return cls.from_dict(data, path, text=text)

    @classmethod
    def from_dict(cls, data: dict, path: Path | None = None, *, text: str | None = None) -> "StationConfig":
        """`text`: the file's text, for the line numbers in messages."""
        where = str(path) if path else "station config"
        base = path.parent if path else Path.cwd()
        check = _Checker(where, text)
        check.keys(data, "", SCHEMA)

        def rel(value):
            return None if value in (None, "") else (base / value).resolve() if not Path(value).is_absolute() else Path(value)

        if "station" not in data:
            raise ConfigError(f"{where}: 'station' is missing (the station's id, e.g. station = \"line1\")")
        station = check_station_id(data["station"])
        mcu = data.get("mcu", {})
        camera = dict(data.get("camera", {}))
        camera.setdefault("source", "renderer")
        if camera["source"] == "recording":
            if "path" not in camera:
                raise ConfigError(f"{where}: 'camera.path' is missing (the recording to replay)")
            camera["path"] = str(rel(camera["path"]))
        zen = data.get("zenoh", {})
        if zen.get("create_token_file") and isinstance(zen.get("token_file"), str) and zen["token_file"]:
            _make_token_file(base / zen["token_file"], check.at("zenoh", "create_token_file"))
        zen = {k: v for k, v in zen.items() if k != "create_token_file"}
        try:   # the token and signing key policy's one home: daemon/secrets.py ("web")
            token, signing_key = station_secrets(zen, path, where)
        except SecretError as exc:
            raise ConfigError(str(exc)) from None
        store = data.get("store", {})
        if isinstance(store, str):
            store = {"path": store}
        limits = StoreLimits(**{k: store[k] for k in STORE_LIMIT_KEYS if k in store})
        if limits.keep_hours < limits.min_keep_hours:
            raise ConfigError(f"{check.at('store', 'keep_hours')}: 'store.keep_hours' ({limits.keep_hours:g}) must "
                              f"be at least 'store.min_keep_hours' ({limits.min_keep_hours:g}): parts younger than "
                              f"that are always kept")
        proc = data.get("processing", {})
        colour = _colour_table(data.get("colour"), camera, rel, where)
        alarms = AlarmLimits(**data.get("alarms", {}))
        return cls(
            station=station, mcu_url=mcu.get("url", ""), camera=camera,
            calibration=rel(data.get("calibration")), recipe=rel(data.get("recipe")),
            store=rel(store.get("path", f"var/{station}.sqlite")), token=token, key=signing_key,
            zenoh_mode=zen.get("mode", "peer"), listen=list(zen.get("listen", [])), connect=list(zen.get("connect", [])),
            trigger_interval=mcu.get("trigger_interval", 4), reject_offset=mcu.get("reject_offset", 0),
            gate_to_laser=mcu.get("gate_to_laser", 0), padding=mcu.get("padding", 0),
            heartbeat_s=float(mcu.get("heartbeat_s", 0.1)), auto_recover=mcu.get("auto_recover", True),
            duty=mcu.get("duty", 128), autostart=mcu.get("autostart", True),
            queue_frames=proc.get("queue_frames", 64), processing_nice=proc.get("nice", 0),
            height_threshold_mm=float(proc.get("height_threshold_mm", 0.5)),
            max_part_mm=float(proc.get("max_part_mm", 500.0)), store_limits=limits, alarms=alarms, source=path, raw=data, colour=colour)


def _colour_table(table: dict | None, camera: dict, rel, where: str) -> dict | None:
    """[colour] with its defaults filled in; its source defaults to the laser camera's recording, whose colour
    frames (docs/recording.md) then replay through the colour head."""
    if table is None:
        return None
    colour = {**COLOUR_DEFAULTS, **table}
    colour.setdefault("source", "recording" if camera["source"] == "recording" else "renderer")
    if colour["source"] == "recording":
        colour.setdefault("pace", camera.get("pace", "realtime"))
        colour["path"] = str(rel(colour["path"])) if "path" in table else camera.get("path")
        if not colour["path"]:
            raise ConfigError(f"{where}: 'colour.path' is missing (the recording whose colour frames to replay)")
    if colour.get("pattern"):
        colour["pattern"] = str(rel(colour["pattern"]))
    return colour


COLOUR_DEFAULTS = {"gate_to_head": 0, "match_mm": 10.0, "wait_s": 2.0, "max_wait_s": 30.0, "queue_shots": 1}


# ---- the schema: every key station.toml may hold, with its type and range ---------------------------------

@dataclass(frozen=True)
class Int:
    lo: int
    hi: int
    what: str = ""

    def problem(self, v):
        if isinstance(v, bool) or not isinstance(v, int) or not self.lo <= v <= self.hi:
            return f"must be a whole number {self.lo}..{self.hi}{self.what}"
        return None


@dataclass(frozen=True)
class Num:
    lo: float
    hi: float
    what: str = ""

    def problem(self, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not self.lo <= v <= self.hi:
            return f"must be a finite number {self.lo:g}..{self.hi:g}{self.what}"
        return None


@dataclass(frozen=True)
class Flag:
    def problem(self, v):
        return None if isinstance(v, bool) else "must be true or false (without quotes)"


@dataclass(frozen=True)
class Text:
    choices: tuple = ()
    what: str = ""

    def problem(self, v):
        if not isinstance(v, str):
            return "must be text in quotes" + (f": one of {', '.join(self.choices)}" if self.choices else self.what)
        if self.choices and v not in self.choices:
            return f"must be one of {', '.join(self.choices)}"
        return None


@dataclass(frozen=True)
class TextList:
    what: str = ""

    def problem(self, v):
        return None if isinstance(v, list) else f"must be a list of text, e.g. [\"tcp/127.0.0.1:7447\"]{self.what}"

    def item_problem(self, v):
        return None if isinstance(v, str) else "must be text in quotes (an endpoint)"


@dataclass(frozen=True)
class Device:
    def problem(self, v):
        if isinstance(v, str) or (isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255):
            return None
        return "must be a V4L2 index 0..255 or a device path in quotes"


@dataclass(frozen=True)
class Either:
    """A value or a table: `store = "path"` or a [store] table."""
    value: object
    table: dict

    def problem(self, v):
        return None if isinstance(v, dict) else self.value.problem(v)


COUNTS = 2 ** 31 - 1
STORE_LIMIT_KEYS = tuple(f.name for f in dataclasses.fields(StoreLimits))
STORE = {
    "path": Text(what=" (the part store's file)"),
    "keep_hours": Num(0.0, 24 * 3650, " hours (delivered parts older are deleted)"),
    "min_keep_hours": Num(0.0, 24 * 3650, " hours (never deleted sooner, whatever the size)"),
    "max_mb": Num(0.001, 1e7, " MB (the store's own budget)"),
    "min_free_mb": Num(0.0, 1e7, " MB (free disk space a write must leave)"),
    "hold_parts": Int(1, 100_000, " parts (held in memory while the disk refuses them)"),
}
SCHEMA = {
    "station": Text(what=" (the station id)"),
    "calibration": Text(what=" (a path)"),
    "recipe": Text(what=" (a path)"),
    "store": Either(Text(what=" (a path) or a [store] table"), STORE),
    "mcu": {
        "url": Text(what=" (a pyserial URL, e.g. /dev/ttyUSB0)"),
        "trigger_interval": Int(1, 32_767, " encoder counts (the MCU takes at most 32767)"),
        "reject_offset": Int(0, 32_767, " encoder counts (the MCU schedules a reject at most 32767 ahead)"),
        "gate_to_laser": Int(0, COUNTS, " encoder counts"),
        "padding": Int(0, 1_000_000, " encoder counts"),
        "heartbeat_s": Num(0.01, 0.3, " s (the MCU stops the belt 400 ms after the last heartbeat)"),
        "auto_recover": Flag(),
        "duty": Int(1, 255, " (motor PWM)"),
        "autostart": Flag(),
    },
    "camera": {
        "source": Text(CAMERA_SOURCES),
        "path": Text(what=" (a recording folder)"),
        "pace": Text(("realtime", "fast")),
        "device": Device(),
        "exposure": Num(0.0, 1e7, " (driver units)"),
        "gain": Num(0.0, 1e4, " (driver units)"),
        "width": Int(1, 65_535, " px"),
        "height": Int(1, 65_535, " px"),
        "fps": Num(0.1, 10_000.0, " frames/s"),
        "laser_channel": Text(("red", "green", "blue")),
        "hardware_triggered": Flag(),
    },
    "colour": {   # the colour head (issue 14): its camera, calibration, where it fires, how long a part waits
        "source": Text(CAMERA_SOURCES),
        "path": Text(what=" (a recording folder with colour frames)"),
        "pace": Text(("realtime", "fast")),
        "pattern": Text(what=" (the projected pattern's PNG; default: the built-in transition pattern)"),
        "device": Device(),
        "exposure": Num(0.0, 1e7, " (driver units)"),
        "gain": Num(0.0, 1e4, " (driver units)"),
        "width": Int(1, 65_535, " px"),
        "height": Int(1, 65_535, " px"),
        "hardware_triggered": Flag(),
        "gate_to_head": Int(0, 32_767, " encoder counts (entry gate -> the colour head's axis; the MCU fires there)"),
        "match_mm": Num(0.1, 1000.0, " mm (a shot this near a laser part's centre is that part's)"),
        "wait_s": Num(0.05, 60.0, " s (a part waits this long past the colour head for its shot)"),
        "max_wait_s": Num(0.1, 3600.0, " s (a part waits at most this long for the colour head)"),
        "queue_shots": Int(1, 64, " shots (waiting for processing; more are dropped, counted)"),
    },
    "processing": {
        "queue_frames": Int(1, 100_000, " frames"),
        "nice": Int(-20, 19, " (the nice value of the processing thread, the MCU link's reader and the part "
                                " flusher; below 0 needs CAP_SYS_NICE)"),
        "height_threshold_mm": Num(0.01, 100.0, " mm"),
        "max_part_mm": Num(1.0, 100_000.0, " mm (the longest part along the belt)"),
    },
    "alarms": {
        "belt_speed_mm_s": Num(0.0, 10_000.0, " mm/s (the belt's set-point; 0: not checked)"),
        "speed_tolerance": Num(0.01, 10.0, " (a fraction of the set-point, e.g. 0.2)"),
        "speed_hold_s": Num(0.0, 3600.0, " s"),
        "serial_errors": Int(1, 1_000_000, " errors (within serial_window_s)"),
        "serial_window_s": Num(1.0, 86_400.0, " s"),
        "dropped_frames": Int(1, 1_000_000, " frames (within dropped_window_s)"),
        "dropped_window_s": Num(1.0, 86_400.0, " s"),
        "latency_budget_ms": Num(1.0, 600_000.0, " ms"),
    },
    # the token and key values are daemon/secrets.py's to check; their names are known here
    "zenoh": {
        "mode": Text(("peer", "client", "router")),
        "listen": TextList(),
        "connect": TextList(),
        "token": None, "token_file": None, "key": None, "key_file": None, "min_token_length": None,
        "create_token_file": Flag(),   # token_file missing: make one (random, 0600) at the first run
    },
}


class _Checker:
    """Walks the parsed TOML against SCHEMA; messages carry `file:line` when the text is known."""

    def __init__(self, where: str, text: str | None) -> None:
        self.where = where
        self.lines = text.splitlines() if text else []

    def keys(self, table: dict, prefix: str, schema: dict) -> None:
        for key, value in table.items():
            name = f"{prefix}{key}"
            if key not in schema:
                near = difflib.get_close_matches(key, list(schema), n=1, cutoff=0.6)
                hint = f" (did you mean '{prefix}{near[0]}'?)" if near else ""
                raise ConfigError(f"{self.at(prefix.rstrip('.'), key)}: unknown key '{name}'{hint}; "
                                  f"known{' in [' + prefix.rstrip('.') + ']' if prefix else ''}: "
                                  f"{', '.join(schema)} (see examples/station.toml)")
            kind = schema[key]
            if kind is None:
                continue
            if isinstance(kind, dict) or isinstance(kind, Either) and isinstance(value, dict):
                sub = kind if isinstance(kind, dict) else kind.table
                if not isinstance(value, dict):
                    raise ConfigError(f"{self.at(prefix.rstrip('.'), key)}: '{name}' must be a table ([{name}])")
                self.keys(value, f"{name}.", sub)
                continue
            problem = kind.problem(value)
            if problem is None and isinstance(kind, TextList):
                for i, item in enumerate(value):
                    problem = kind.item_problem(item)
                    if problem is not None:
                        name = f"{name}[{i}]"
                        break
            if problem is not None:
                raise ConfigError(f"{self.at(prefix.rstrip('.'), key)}: '{name}' {problem}, got {_shown(value)}")

    def at(self, table: str, key: str) -> str:
        """`file:line` of `key` in `[table]` ('' for the top level), or just the file when not found."""
        line = _line_of(self.lines, table, key)
        return f"{self.where}:{line}" if line else self.where


def _line_of(lines: list[str], table: str, key: str) -> int | None:
    """The line defining `key` in `table`: `key = ...` under [table], a dotted `table.key = ...` above any
    table, or the `[table.key]` header itself."""
    section = ""
    key_re = re.compile(r'^\s*(?:"?' + re.escape(key) + r'"?)\s*=')
    dotted = re.compile(r'^\s*' + re.escape(f"{table}.{key}") + r'\s*=') if table else None
    header = re.compile(r'^\s*\[\s*' + re.escape(f"{table}.{key}" if table else key) + r'\s*\]')
    for n, line in enumerate(lines, 1):
        h = re.match(r"^\s*\[\s*([^\]]+?)\s*\]", line)
        if header.match(line):
            return n
        if h:
            section = h.group(1).strip()
            continue
        if section == table and key_re.match(line):
            return n
        if section == "" and dotted is not None and dotted.match(line):
            return n
    return None


def _make_token_file(path: Path, where: str) -> None:
    """A new random command token in `path` (mode 0600, created exclusively: an existing file is never
    replaced), for a station whose config asks for one (examples/station.toml): no shared placeholder."""
    import logging
    import os
    import secrets

    if path.exists():
        return
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return                      # made meanwhile by another start
    except OSError as exc:
        raise ConfigError(f"{where}: cannot make the token file {path} ({exc.strerror}); create it yourself: "
                          f"`openssl rand -hex 16 > {path}; chmod 600 {path}`") from None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(16) + "\n")
    logging.getLogger(__name__).warning("made a new command token in %s (commands need it)", path)


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."

"""station.toml: the edge daemon's settings, validated on load with messages that name the key at fault."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import StripelineError
from ..files import read_toml
from stripeline.proto.keys import check_station_id


class ConfigError(StripelineError):
    """station.toml is missing, unreadable or has a bad value; the message names the key."""


CAMERA_SOURCES = ("device", "recording", "renderer")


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
    trigger_interval: int = 4          # encoder counts between camera triggers
    reject_offset: int = 0             # encoder counts from the laser line to the diverter
    gate_to_laser: int = 0             # encoder counts from the entry gate's beam to the laser line
    padding: int = 0                   # counts added each side of a gate window before cutting
    heartbeat_s: float = 0.1
    auto_recover: bool = True          # restart the belt after a heartbeat fault once the link is healthy again
    duty: int = 128                    # motor PWM duty 1..255 when started
    autostart: bool = True             # start the belt when the daemon starts (else wait for cmd/start)
    queue_frames: int = 64
    height_threshold_mm: float = 0.5
    source: Path | None = None         # the file it came from (relative paths resolve against its folder)
    raw: dict = field(default_factory=dict)

    def public(self) -> dict:
        """What the `config` queryable answers: everything but the token."""
        out = {k: (str(v) if isinstance(v, Path) else v) for k, v in self.__dict__.items()
               if k not in ("token", "raw", "source")}
        return out

    @classmethod
    def load(cls, path) -> "StationConfig":
        path = Path(path)
        return cls.from_dict(read_toml(path, ConfigError, "station config", "see examples/station.toml"), path)

    @classmethod
    def from_dict(cls, data: dict, path: Path | None = None) -> "StationConfig":
        where = str(path) if path else "station config"
        base = path.parent if path else Path.cwd()

        def need(table: dict, key: str, kind, name: str):
            if key not in table:
                raise ConfigError(f"{where}: '{name}' is missing")
            value = table[key]
            if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
                raise ConfigError(f"{where}: '{name}' must be {getattr(kind, '__name__', kind)}, got {value!r}")
            return value

        def rel(value):
            return None if value in (None, "") else (base / value).resolve() if not Path(value).is_absolute() else Path(value)

        station = check_station_id(need(data, "station", str, "station"))
        mcu = data.get("mcu", {})
        camera = dict(data.get("camera", {}))
        src = camera.get("source", "renderer")
        if src not in CAMERA_SOURCES:
            raise ConfigError(f"{where}: 'camera.source' must be one of {', '.join(CAMERA_SOURCES)}, got {src!r}")
        camera["source"] = src
        if src == "recording":
            camera["path"] = str(rel(need(camera, "path", str, "camera.path")))
        zen = data.get("zenoh", {})
        token = zen.get("token", "")
        if not isinstance(token, str) or len(token) < 8:
            raise ConfigError(f"{where}: 'zenoh.token' must be a string of at least 8 characters (commands need it)")
        ints = {}
        for key, default in (("trigger_interval", 4), ("reject_offset", 0), ("gate_to_laser", 0), ("padding", 0)):
            value = mcu.get(key, default)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ConfigError(f"{where}: 'mcu.{key}' must be a whole number of encoder counts >= 0, got {value!r}")
            ints[key] = value
        if ints["trigger_interval"] < 1:
            raise ConfigError(f"{where}: 'mcu.trigger_interval' must be at least 1 count")
        proc = data.get("processing", {})
        return cls(
            station=station, mcu_url=str(mcu.get("url", "")), camera=camera,
            calibration=rel(data.get("calibration")), recipe=rel(data.get("recipe")),
            store=rel(data.get("store", f"var/{station}.sqlite")), token=token,
            zenoh_mode=zen.get("mode", "peer"), listen=list(zen.get("listen", [])), connect=list(zen.get("connect", [])),
            heartbeat_s=float(mcu.get("heartbeat_s", 0.1)), auto_recover=bool(mcu.get("auto_recover", True)),
            duty=_duty(mcu.get("duty", 128), where), autostart=bool(mcu.get("autostart", True)),
            queue_frames=int(proc.get("queue_frames", 64)), height_threshold_mm=float(proc.get("height_threshold_mm", 0.5)),
            source=path, raw=data, **ints)


def _duty(value, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 255:
        raise ConfigError(f"{where}: 'mcu.duty' must be a whole number 1..255 (motor PWM), got {value!r}")
    return value

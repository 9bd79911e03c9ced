"""The station's Zenoh key space (proto/zenoh.md), in one place for the edge that publishes and the hosts that listen."""

from __future__ import annotations

from dataclasses import dataclass

from .errors import StripelineError

ROOT = "stripeline"
# The station's commands, each served at `stripeline/<station>/cmd/<name>` with the station's token.
COMMANDS = ("start", "stop", "recipe")
_FORBIDDEN = "/*$?#@ "


def check_station_id(station: str) -> str:
    """A station id is one Zenoh key chunk; anything else could address other stations' keys."""
    if not isinstance(station, str) or not station or any(c in station for c in _FORBIDDEN):
        raise StripelineError(f"station id {station!r} must be one non-empty key chunk without / * $ ? # @ or spaces")
    return station


@dataclass(frozen=True)
class StationKeys:
    """Every key of one station; a station chunk with `*` (`"*"`, `"line-*"`) gives the key patterns a
    host subscribes to for several stations."""

    station: str

    def __post_init__(self) -> None:
        check_station_id(self.station.replace("*", "x") if isinstance(self.station, str) else self.station)

    @property
    def base(self) -> str:
        return f"{ROOT}/{self.station}"

    def key(self, chunk: str) -> str:
        return f"{self.base}/{chunk}"

    @property
    def part(self) -> str:
        return self.key("part")

    @property
    def heightmap(self) -> str:
        return self.key("heightmap")

    @property
    def profile(self) -> str:
        return self.key("profile")

    @property
    def status(self) -> str:
        return self.key("status")

    @property
    def alive(self) -> str:
        return self.key("alive")

    @property
    def alarm(self) -> str:
        """Alarms raised and cleared by the edge's health rules (one JSON object per change)."""
        return self.key("alarm")

    @property
    def frame(self) -> str:
        """The live sensor view: a downscaled, throttled camera frame with the extracted stripe."""
        return self.key("frame")

    @property
    def colour_heightmap(self) -> str:
        """The colour (one-shot) head's height map of a part, on the laser map's grid."""
        return self.key("colour/heightmap")

    @property
    def colour_cloud(self) -> str:
        """The colour head's decimated point cloud of a part (belt frame, mm)."""
        return self.key("colour/cloud")

    @property
    def part_last(self) -> str:
        return self.key("part/last")

    def parts(self, since: int | None = None, limit: int | None = None) -> str:
        """The `parts` queryable, with its selector parameters when given."""
        params = [f"{name}={int(value)}" for name, value in (("since", since), ("limit", limit)) if value is not None]
        return self.key("parts") + (("?" + ";".join(params)) if params else "")

    @property
    def config(self) -> str:
        return self.key("config")

    @property
    def calibration(self) -> str:
        return self.key("calibration")

    def cmd(self, name: str) -> str:
        if name not in COMMANDS:
            raise StripelineError(f"unknown station command {name!r}; the commands are {', '.join(COMMANDS)}")
        return self.key(f"cmd/{name}")


def station_of(key: str) -> str | None:
    """The station id in a key `stripeline/<station>/...`, or None when the key is not in the key space."""
    bits = str(key).split("/")
    if len(bits) < 3 or bits[0] != ROOT:
        return None
    try:
        return check_station_id(bits[1])
    except StripelineError:
        return None

"""The payloads on the station's Zenoh keys (proto/zenoh.md): their fields, types and ranges in one place, and parsers that check them."""

from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
import struct
import sys
from array import array
from dataclasses import dataclass
from typing import Any

from .errors import StripelineError
from .keys import check_station_id

# Bounds on what a receiver decodes: a message over them is refused before it is parsed.
MAX_MESSAGE_BYTES = 256 * 1024          # one part, status or command reply (a part is about 1 KiB)
MAX_PARTS_REPLY = 5000                  # parts in one `parts?since=` reply (the queryable's own limit)
MAX_REPLY_BYTES = 16 * 1024 * 1024      # one `parts?since=` reply
MAX_HEIGHTMAP_CELLS = 1 << 20           # rows * cols of one part's height map (4 MiB of float32)
MAX_HEIGHTMAP_SIDE = 8192
MAX_TEXT = 256                          # ids, class names, recipe and model names
MAX_LIST = 100                          # faults, warnings, counters

MAX_MM = 1e5                            # no belt, part or position on a station is 100 m
MAX_COUNT = 2 ** 63 - 1                 # encoder counts and sequence numbers fit a signed 64-bit integer
MAX_UNIX_T = 1e11                       # UNIX seconds (year 5138)

ADVICE = "check that the sender is a stripeline station with the same stripeline-proto version as this receiver"


class PayloadError(StripelineError):
    """A message on a station key does not match its schema; `field` names the field at fault (None: the whole message)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# ---- field types: each checks one value and returns it, or says what it must be --------------------------

class Kind(ABC):
    """The type and range of one field's value."""

    @abstractmethod
    def problem(self, value: Any) -> str | None:
        """None when `value` fits, else what it must be (for the error message)."""

    def items(self, value: Any):
        """(suffix, item, kind) for each nested value to check after this one (lists, pairs, mappings)."""
        return ()


@dataclass(frozen=True)
class Number(Kind):
    lo: float
    hi: float

    def problem(self, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"must be a number from {self.lo:g} to {self.hi:g}"
        if not math.isfinite(value):
            return "must be a finite number (not NaN or infinite)"
        if not self.lo <= value <= self.hi:
            return f"must be from {self.lo:g} to {self.hi:g}"
        return None


@dataclass(frozen=True)
class Integer(Kind):
    lo: int
    hi: int = MAX_COUNT

    def problem(self, value):
        if isinstance(value, bool) or not isinstance(value, int):
            return f"must be a whole number from {self.lo} to {self.hi}"
        if not self.lo <= value <= self.hi:
            return f"must be from {self.lo} to {self.hi}"
        return None


@dataclass(frozen=True)
class Text(Kind):
    max_len: int = MAX_TEXT
    choices: tuple[str, ...] = ()

    def problem(self, value):
        if not isinstance(value, str):
            return "must be text" + (f", one of {', '.join(self.choices)}" if self.choices else "")
        if self.choices and value not in self.choices:
            return f"must be one of {', '.join(self.choices)}"
        if len(value) > self.max_len:
            return f"must be at most {self.max_len} characters"
        return None


@dataclass(frozen=True)
class Hex(Kind):
    """An id of exactly `length` lowercase hex digits (a part's uid, a daemon run's boot id)."""

    length: int

    def problem(self, value):
        if not isinstance(value, str) or len(value) != self.length or value.strip("0123456789abcdef"):
            return f"must be {self.length} lowercase hex digits"
        return None


class StationId(Kind):
    def problem(self, value):
        try:
            check_station_id(value)
        except StripelineError:
            return "must be a station id (one key chunk without / * $ ? # @ or spaces)"
        return None


class Flag(Kind):
    def problem(self, value):
        return None if isinstance(value, bool) else "must be true or false"


@dataclass(frozen=True)
class AnyObject(Kind):
    """A JSON object passed on as it is (its size is bounded by the message's)."""

    nullable: bool = False

    def problem(self, value):
        if value is None and self.nullable:
            return None
        return None if isinstance(value, dict) else "must be a JSON object" + (" or null" if self.nullable else "")


@dataclass(frozen=True)
class Pair(Kind):
    of: Kind

    def problem(self, value):
        return None if isinstance(value, list) and len(value) == 2 else "must be a list of two values"

    def items(self, value):
        return ((f"[{i}]", item, self.of) for i, item in enumerate(value))


@dataclass(frozen=True)
class ListOf(Kind):
    of: Kind
    max_len: int = MAX_LIST

    def problem(self, value):
        if not isinstance(value, list):
            return "must be a list"
        return None if len(value) <= self.max_len else f"must hold at most {self.max_len} items"

    def items(self, value):
        return ((f"[{i}]", item, self.of) for i, item in enumerate(value))


@dataclass(frozen=True)
class MappingOf(Kind):
    of: Kind
    max_len: int = MAX_LIST

    def problem(self, value):
        if not isinstance(value, dict):
            return "must be a JSON object"
        if len(value) > self.max_len:
            return f"must hold at most {self.max_len} entries"
        too_long = [k for k in value if len(k) > MAX_TEXT]
        return f"has a key longer than {MAX_TEXT} characters" if too_long else None

    def items(self, value):
        return ((f".{k}", item, self.of) for k, item in value.items())


@dataclass(frozen=True)
class Nested(Kind):
    """A JSON object whose named fields have kinds of their own (others pass through, as in a Schema)."""

    fields: tuple  # of Field

    def problem(self, value):
        if not isinstance(value, dict):
            return "must be a JSON object"
        missing = [f.name for f in self.fields if f.required and f.name not in value]
        return f"is missing {missing[0]!r}" if missing else None

    def items(self, value):
        return ((f".{f.name}", value[f.name], f.kind) for f in self.fields if f.name in value)


@dataclass(frozen=True)
class Field:
    name: str
    kind: Kind
    required: bool = False


@dataclass(frozen=True)
class Schema:
    """The fields of one message. Fields not named here pass through unchecked (newer stations may add some)."""

    what: str
    fields: tuple[Field, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def check(self, obj: Any) -> dict:
        if not isinstance(obj, dict):
            raise PayloadError(f"{self.what} must be a JSON object, got {type(obj).__name__}; {ADVICE}")
        for f in self.fields:
            if f.name not in obj:
                if f.required:
                    raise PayloadError(f"{self.what}: field {f.name!r} is missing; {ADVICE}", f.name)
                continue
            self._check_value(f.name, obj[f.name], f.kind)
        return obj

    def _check_value(self, name: str, value: Any, kind: Kind) -> None:
        problem = kind.problem(value)
        if problem is not None:
            raise PayloadError(f"{self.what}: field {name!r} {problem}, got {_shown(value)}; {ADVICE}", name)
        for suffix, item, item_kind in kind.items(value):
            self._check_value(name + suffix, item, item_kind)


# ---- the messages ------------------------------------------------------------------------------------------

HEIGHT = Number(-MAX_MM, MAX_MM)
COUNT = Integer(-MAX_COUNT - 1)
SEQ = Integer(1)
UNIX_T = Number(0.0, MAX_UNIX_T)
TALLY = Integer(0)

HEADS = ("laser", "colour")
MEASUREMENTS = ("max_height_mm", "mean_height_mm", "top_range_mm", "slope_deg", "volume_mm3", "footprint_mm2")
# one head's own result for a part (the part message's heads.laser / heads.colour)
HEAD_RESULT = Nested((
    Field("max_height_mm", HEIGHT, required=True),
    Field("mean_height_mm", HEIGHT),
    Field("top_range_mm", Number(0.0, MAX_MM)),
    Field("slope_deg", Number(0.0, 90.0)),
    Field("volume_mm3", Number(0.0, MAX_MM ** 3)),
    Field("footprint_mm2", Number(0.0, MAX_MM ** 2)),
    Field("class", Text()),
    Field("decision", Text(choices=("pass", "fail"))),
    Field("capture_count", COUNT),       # colour: the CAPTURE event's count the shot fired at
    Field("points", TALLY),              # colour: points reconstructed in the shot
    Field("process_ms", Number(0.0, 1e7)),
))

PART = Schema("part message", (
    Field("id", Text(), required=True),
    Field("station", StationId(), required=True),
    Field("seq", SEQ, required=True),
    Field("uid", Hex(32)),          # uuid4 hex: the part's identity across restarts and stations
    Field("boot_id", Hex(16)),      # the daemon run that measured it (seq restarts with a new store)
    Field("t", UNIX_T, required=True),
    Field("class", Text(), required=True),
    Field("decision", Text(choices=("pass", "fail")), required=True),
    Field("max_height_mm", HEIGHT),
    Field("mean_height_mm", HEIGHT),
    Field("top_range_mm", Number(0.0, MAX_MM)),
    Field("slope_deg", Number(0.0, 90.0)),
    Field("volume_mm3", Number(0.0, MAX_MM ** 3)),
    Field("footprint_mm2", Number(0.0, MAX_MM ** 2)),
    Field("centroid_mm", Pair(HEIGHT)),
    Field("encoder_span", Pair(COUNT)),
    Field("probability", Number(0.0, 1.0)),
    Field("model_id", Text()),
    Field("recipe", Text()),
    Field("encoder_start", COUNT),
    Field("encoder_end", COUNT),
    Field("gate_in", COUNT),
    Field("gate_out", COUNT),
    Field("centre_count", COUNT),
    Field("reject_at", COUNT),
    Field("failed_limits", ListOf(AnyObject())),   # [{limit, value, min, max}] (edge parts.recipe.limit_failures)
    # issue 14: a station with two heads (laser, colour) measures each part twice
    Field("heads", Nested((Field("laser", HEAD_RESULT), Field("colour", HEAD_RESULT)))),
    Field("class_head", Text(choices=HEADS + ("both",))),
    Field("agreement", MappingOf(HEIGHT, max_len=len(MEASUREMENTS) + 1)),   # colour minus laser, per measurement
    Field("disagree", Flag()),
    Field("missing_head", Text(choices=HEADS)),
    Field("missing_reason", Text(1000)),
    # issue 12: a part that passed but could not be measured is published with why, never dropped
    Field("not_measured", Text(1000)),
    Field("review", Text(1000)),        # measured, but flagged for review (a gate/laser disagreement)
))

HEIGHTMAP_DTYPE = "<f4"                 # numpy's name for it: little-endian IEEE-754 float32
CELL_BYTES = struct.calcsize("<f")
HEIGHTMAP_ATTACHMENT = Schema("height map attachment", (
    Field("seq", SEQ, required=True),
    Field("id", Text(), required=True),
    Field("shape", Pair(Integer(1, MAX_HEIGHTMAP_SIDE)), required=True),
    Field("dtype", Text(choices=(HEIGHTMAP_DTYPE,)), required=True),
    Field("pitch_mm", Pair(Number(1e-6, MAX_MM))),
    Field("origin_mm", Pair(HEIGHT)),
    Field("units", Text()),
    Field("frame", Text()),
))

MAX_CLOUD_POINTS = 20_000               # one part's decimated colour-head cloud (the edge sends at most 5000)
CLOUD_ATTACHMENT = Schema("colour cloud attachment", (
    Field("seq", SEQ, required=True),
    Field("id", Text(), required=True),
    Field("shape", Pair(Integer(0, MAX_CLOUD_POINTS)), required=True),   # [points, 3]
    Field("dtype", Text(choices=(HEIGHTMAP_DTYPE,)), required=True),
    Field("frame", Text()),
    Field("decimated_from", TALLY),
))

STATUS = Schema("status message", (
    Field("station", StationId(), required=True),
    Field("t", UNIX_T, required=True),
    Field("running", Flag()),
    Field("belt_speed_mm_s", Number(-MAX_MM, MAX_MM)),
    Field("encoder", COUNT),
    Field("queue", TALLY),
    Field("faults", ListOf(Text(1000))),
    Field("fault_log", ListOf(AnyObject())),     # [{text, count, first, last}], sent when the faults change
    Field("counters", MappingOf(Number(0.0, float(MAX_COUNT)))),
    Field("pending", TALLY),
    Field("published", TALLY),
    Field("publish_errors", TALLY),
    Field("camera", AnyObject(nullable=True)),
    Field("camera_warnings", ListOf(Text(1000))),
    Field("mcu", AnyObject(nullable=True)),
    Field("alarms", ListOf(AnyObject())),        # the alarms active now, each as in ALARM (no t, seq)
    Field("alarm_log", ListOf(AnyObject())),     # the newest alarm changes, oldest first
))

COMMAND_REPLY = Schema("command reply", (
    Field("ok", Flag(), required=True),
    Field("command", Text()),
    Field("error", Text(2000)),
))


# ---- parsers -----------------------------------------------------------------------------------------------

def _json(data: bytes | str, what: str, max_bytes: int) -> Any:
    size = len(data)
    if size > max_bytes:
        raise PayloadError(f"{what} is {size} bytes, over the {max_bytes} a receiver takes; {ADVICE}")
    try:
        return json.loads(data if isinstance(data, str) else bytes(data).decode("utf-8"))
    except UnicodeDecodeError:
        raise PayloadError(f"{what} is not UTF-8 text; {ADVICE}") from None
    except RecursionError:
        raise PayloadError(f"{what} nests too deeply to be a station message; {ADVICE}") from None
    except ValueError as exc:  # JSONDecodeError, and integers too long to convert
        raise PayloadError(f"{what} is not JSON ({exc}); {ADVICE}") from None


def parse_part(data: bytes | str, station: str | None = None) -> dict:
    """One `part` sample (or `part/last` reply) -> its dict, checked; `station`: the station whose key it came on."""
    part = PART.check(_json(data, PART.what, MAX_MESSAGE_BYTES))
    _same_station(PART, part, station)
    return part


def parse_parts_reply(data: bytes | str, station: str | None = None) -> list[dict]:
    """A `parts?since=` reply -> its parts, each checked; one bad part refuses the reply (it came from one store)."""
    parts = _json(data, "parts reply", MAX_REPLY_BYTES)
    if not isinstance(parts, list):
        raise PayloadError(f"parts reply must be a JSON array of parts, got {type(parts).__name__}; {ADVICE}")
    if len(parts) > MAX_PARTS_REPLY:
        raise PayloadError(f"parts reply holds {len(parts)} parts, over the {MAX_PARTS_REPLY} a receiver takes; {ADVICE}")
    for part in parts:
        PART.check(part)
        _same_station(PART, part, station)
    return parts


def parse_heightmap_attachment(data: bytes | str) -> dict:
    """The JSON attachment of a `heightmap` sample -> its dict, checked (the shape's cells bounded)."""
    meta = HEIGHTMAP_ATTACHMENT.check(_json(data, HEIGHTMAP_ATTACHMENT.what, MAX_MESSAGE_BYTES))
    rows, cols = meta["shape"]
    if rows * cols > MAX_HEIGHTMAP_CELLS:
        raise PayloadError(f"{HEIGHTMAP_ATTACHMENT.what}: field 'shape' {rows} x {cols} is over the "
                           f"{MAX_HEIGHTMAP_CELLS} cells a receiver takes; {ADVICE}", "shape")
    return meta


def decode_heightmap(meta: dict, payload: bytes) -> array:
    """A `heightmap` payload -> its cells, row-major float32 (mm, NaN unseen), after its checked attachment `meta`."""
    rows, cols = meta["shape"]
    want = rows * cols * CELL_BYTES
    if len(payload) != want:
        raise PayloadError(f"height map payload is {len(payload)} bytes but field 'shape' {rows} x {cols} of "
                           f"{HEIGHTMAP_DTYPE} needs {want}; {ADVICE}", "shape")
    cells = array("f")
    cells.frombytes(payload)
    if sys.byteorder != "little":
        cells.byteswap()
    return cells


def parse_cloud_attachment(data: bytes | str) -> dict:
    """The JSON attachment of a `colour/cloud` sample -> its dict, checked (N x 3 points, N bounded)."""
    meta = CLOUD_ATTACHMENT.check(_json(data, CLOUD_ATTACHMENT.what, MAX_MESSAGE_BYTES))
    if meta["shape"][1] != 3:
        raise PayloadError(f"{CLOUD_ATTACHMENT.what}: field 'shape' must be [points, 3] (x, y, z), got "
                           f"{_shown(meta['shape'])}; {ADVICE}", "shape")
    return meta


def decode_cloud(meta: dict, payload: bytes) -> array:
    """A `colour/cloud` payload -> its floats (x, y, z per point, mm), after its checked attachment `meta`."""
    points = meta["shape"][0]
    want = points * 3 * CELL_BYTES
    if len(payload) != want:
        raise PayloadError(f"colour cloud payload is {len(payload)} bytes but field 'shape' {points} x 3 of "
                           f"{HEIGHTMAP_DTYPE} needs {want}; {ADVICE}", "shape")
    values = array("f")
    values.frombytes(payload)
    if sys.byteorder != "little":
        values.byteswap()
    return values


def parse_status(data: bytes | str, station: str | None = None) -> dict:
    """One `status` sample -> its dict, checked; `station`: the station whose key it came on."""
    status = STATUS.check(_json(data, STATUS.what, MAX_MESSAGE_BYTES))
    _same_station(STATUS, status, station)
    return status


def parse_command_reply(data: bytes | str) -> dict:
    """A `cmd/<name>` reply (ok or error) -> its dict, checked."""
    return COMMAND_REPLY.check(_json(data, COMMAND_REPLY.what, MAX_MESSAGE_BYTES))


def _same_station(schema: Schema, obj: dict, station: str | None) -> None:
    if station is not None and obj["station"] != station:
        raise PayloadError(f"{schema.what}: field 'station' is {_shown(obj['station'])} but it came from station "
                           f"{station!r}; a station publishes under its own id only", "station")


# ---- alarms (issue 13): `alarm`, one message per change; the active ones are also in status' `alarms` --------

@dataclass(frozen=True)
class OrNull(Kind):
    of: Kind

    def problem(self, value):
        if value is None:
            return None
        problem = self.of.problem(value)
        return None if problem is None else f"{problem} or null"


ALARM_STATES = ("raised", "cleared")
ALARM_SEVERITIES = ("fault", "warning")
ALARM_FIELDS = (
    Field("id", Text(), required=True),            # the rule, e.g. belt_speed, mcu_fault:jam (docs/station.md)
    Field("state", Text(choices=ALARM_STATES), required=True),
    Field("severity", Text(choices=ALARM_SEVERITIES), required=True),
    Field("text", Text(1000), required=True),      # a plain sentence: what is wrong and what to do
    Field("raised", UNIX_T, required=True),
)
ALARM = Schema("alarm message", (
    Field("station", StationId(), required=True),
    Field("t", UNIX_T, required=True),             # when this change happened
    Field("seq", SEQ, required=True),              # per daemon run, one more per change
    *ALARM_FIELDS,
    Field("cleared", OrNull(UNIX_T)),              # null while raised
))


def parse_alarm(data: bytes | str, station: str | None = None) -> dict:
    """One `alarm` sample -> its dict, checked; `station`: the station whose key it came on."""
    alarm = ALARM.check(_json(data, ALARM.what, MAX_MESSAGE_BYTES))
    if (alarm["state"] == "cleared") != isinstance(alarm.get("cleared"), (int, float)):
        raise PayloadError(f"{ALARM.what}: field 'cleared' must be a time when state is 'cleared' and null "
                           f"while 'raised'; {ADVICE}", "cleared")
    _same_station(ALARM, alarm, station)
    return alarm

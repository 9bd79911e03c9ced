"""The host's live picture of every station it hears on Zenoh: parts (gap-filled, de-duplicated by part identity),
status, liveliness; with a station's key, only what that station signed."""

from __future__ import annotations

import collections
import json
import logging
import math
import threading
import time
from array import array
from dataclasses import dataclass, field

import zenoh

from stripeline.proto import payloads
from stripeline.proto.errors import StripelineError
from stripeline.proto.frame import check_frame_png, parse_frame_attachment
from stripeline.proto.keys import COMMANDS, StationKeys, check_station_id, station_of
from stripeline.proto.payloads import (PayloadError, decode_heightmap, parse_command_reply, parse_heightmap_attachment,
                                       parse_part, parse_parts_reply, parse_status)
from stripeline.proto.signing import verify
from stripeline.proto.uart.constants import fault_names

from .alarms import AlarmBook
from .picture import SCALE_MM, finite_range, recipe_scale

log = logging.getLogger(__name__)

STALE_S = 3.0          # no status for this long: the station is shown offline even if its token lingers
RECENT = 200           # parts kept per station: the table shows the newest 20, the trend charts all of them
SILENT_S = 5.0         # no status for this long: the host raises "station gone silent" (alarms.AlarmBook)
SPEED_POINTS = 300     # belt-speed samples kept per station for the chart
MAX_STATIONS = 256     # stations one dashboard keeps; samples from more are refused (counted)
LOGGED_REFUSALS = 10   # refusals of one kind logged each; after that every REFUSAL_LOG_EVERY-th
REFUSAL_LOG_EVERY = 1000
MAX_CLASSES = 64       # class names counted per station; more are counted together as OTHER_CLASS
OTHER_CLASS = "(other)"
PART_FLAGS = ("not_measured", "review")   # a part's reasons a person should see: counted per station
SEEN_PARTS = 20000     # part identities remembered per station for de-duplication (oldest forgotten first)


# an active alarm as the status sample lists it: the alarm message's own fields (no station, t or seq)
STATUS_ALARM = payloads.Schema("status sample's alarm", payloads.ALARM_FIELDS)


class RefusedError(PayloadError):
    """A well-formed message this host will not take (e.g. from one station too many)."""


class SignatureError(RefusedError):
    """A message from a station whose key this host has, without that key's good signature; `kind` is what
    it is counted as ("part unsigned", "status forged", ...)."""

    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message, "sig")
        self.kind = kind


def part_identity(part: dict) -> tuple:
    """What makes two part messages the same part: its uid; else its daemon run and seq; else its seq alone
    (a station from before part identity). Seq alone is not enough: a store that restarts counts from 1."""
    if isinstance(part.get("uid"), str):
        return ("uid", part["uid"])
    if isinstance(part.get("boot_id"), str):
        return ("boot", part["boot_id"], part["seq"])
    return ("seq", part["seq"])


@dataclass(frozen=True)
class HeightMap:
    """One part's height map as received: row-major float32 cells (mm, NaN unseen) and its seen range."""

    rows: int
    cols: int
    cells: array
    lo: float
    hi: float

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)


@dataclass
class StationView:
    station: str
    alive: bool = False
    last_status: dict = field(default_factory=dict)
    last_status_t: float = 0.0
    heard_t: float = 0.0                         # the last status's arrival, kept when the token goes (silent rule)
    parts: collections.deque = field(default_factory=lambda: collections.deque(maxlen=RECENT))
    seen: collections.OrderedDict = field(default_factory=collections.OrderedDict)   # part identities taken
    seqs: set = field(default_factory=set)       # seqs taken in the station's current store (for gap filling)
    last_seq: int = 0
    last_t: float = 0.0                          # measuring time of the newest part taken
    boot_id: str | None = None                   # the daemon run of the newest part taken
    signing: bool = False                        # this host has the station's key: unsigned or forged are refused
    counts: collections.Counter = field(default_factory=collections.Counter)
    decisions: collections.Counter = field(default_factory=collections.Counter)
    flags: collections.Counter = field(default_factory=collections.Counter)   # parts "not_measured", for "review"
    speed: collections.deque = field(default_factory=lambda: collections.deque(maxlen=SPEED_POINTS))
    heightmap: HeightMap | None = None
    hm_meta: dict | None = None
    colour_heightmap: HeightMap | None = None      # issue 14: the colour head's map of a part, on the laser grid
    colour_meta: dict | None = None
    frame_png: bytes | None = None                 # the live sensor view's newest frame (proto.frame)
    frame_meta: dict | None = None
    limits: dict | None = None                     # the recipe's limits from the station's `config` ({name: [lo, hi]})
    alarms: AlarmBook | None = None
    scale_mm: tuple[float, float] = SCALE_MM       # its height maps' colour scale: belt to its recipe's top
    caught_up: bool = False       # the recent history has been fetched once

    def resume_from(self) -> int:
        """The seq after which parts may be missing here: the first hole in what was seen, else the newest."""
        if not self.seqs:
            return 0
        lo = min(self.seqs)
        for seq in range(lo, self.last_seq + 1):
            if seq not in self.seqs:
                return seq - 1
        return self.last_seq

    @property
    def online(self) -> bool:
        return self.alive and (time.time() - self.last_status_t) < STALE_S

    def summary(self) -> dict:
        return {"station": self.station, "online": self.online, "alive": self.alive,
                "status": self.last_status, "counts": dict(self.counts), "decisions": dict(self.decisions),
                "flags": {k: self.flags[k] for k in PART_FLAGS},
                "parts": list(self.parts), "speed": list(self.speed), "last_seq": self.last_seq,
                "heightmap": self.hm_meta, "colour_heightmap": self.colour_meta, "frame": self.frame_meta,
                "limits": self.limits, "scale_mm": list(self.scale_mm),
                "alarms": self.alarms.summary() if self.alarms else None,
                "signing": self.signing}


class HostModel:
    """Subscribes to `stripeline/*/...` and keeps a StationView per station.

    Parts arrive live; when a seq is skipped (this host was away, or the link dropped) or a station (re)appears,
    the missing ones are fetched from the station's `parts?since=SEQ` queryable. Each seq is taken once.
    `listeners` get an event dict for every change (the web page's live feed hangs off this).
    """

    def __init__(self, session: zenoh.Session, stations: str = "*", *, keys: dict[str, bytes] | None = None,
                 scale_mm: tuple[float, float] = SCALE_MM, silent_s: float = SILENT_S) -> None:
        lo, hi = scale_mm
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise StripelineError(f"the height colour scale must be two finite mm with low < high, got {scale_mm!r}")
        if not (math.isfinite(silent_s) and silent_s > 0):
            raise StripelineError(f"the silent-station alarm's delay must be a finite number of seconds > 0, got {silent_s!r}")
        self.session = session
        self.silent_s = float(silent_s)
        # one colour scale for every part (picture.SCALE_MM says why): a low part looks low
        self.scale_mm = (float(lo), float(hi))
        self.keys = StationKeys(stations)
        self.signing_keys = dict(keys or {})    # station -> key (proto.signing); stations not named: unchecked
        self.stations: dict[str, StationView] = {}
        self.listeners: list = []
        self.refused: collections.Counter = collections.Counter()   # message kind -> refused, since start
        self.last_refusal = ""
        self._lock = threading.RLock()
        self._threads: list[threading.Thread] = []

    def start(self) -> "HostModel":
        s = self.session
        self._subs = [
            (s.declare_subscriber(self.keys.part), self._on_part),
            (s.declare_subscriber(self.keys.heightmap), self._on_heightmap),
            (s.declare_subscriber(self.keys.status), self._on_status),
            (s.declare_subscriber(self.keys.alarm), self._on_alarm),
            (s.declare_subscriber(self.keys.frame), self._on_frame),
            (s.declare_subscriber(self.keys.colour_heightmap), self._on_colour_heightmap),
            (s.liveliness().declare_subscriber(self.keys.alive, history=True), self._on_alive),
        ]
        for sub, handler in self._subs:
            t = threading.Thread(target=self._pump, args=(sub, handler), daemon=True, name="host-sub")
            t.start()
            self._threads.append(t)
        self._ticking = threading.Event()
        t = threading.Thread(target=self._tick_loop, daemon=True, name="host-silent")
        t.start()
        self._threads.append(t)
        return self

    def close(self) -> None:
        if hasattr(self, "_ticking"):
            self._ticking.set()
        for sub, _ in getattr(self, "_subs", []):
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass

    # ---- plumbing ----

    def _pump(self, sub, handler) -> None:
        for sample in sub:  # channel subscriber: ends when undeclared or the session closes
            try:
                handler(sample)
            except SignatureError as exc:
                self._refuse(exc.kind, sample.key_expr, exc)
            except PayloadError as exc:
                self._refuse(str(sample.key_expr).rsplit("/", 1)[-1], sample.key_expr, exc)
            except Exception:  # a bug in a handler must not stop the feed
                log.exception("sample on %s not handled", sample.key_expr)

    def _refuse(self, kind: str, source, exc: PayloadError) -> None:
        """Count a message that failed its schema (proto.payloads) and say so, without flooding the log."""
        with self._lock:
            self.refused[kind] += 1
            n = self.refused[kind]
            self.last_refusal = f"{source}: {exc}"
        if n <= LOGGED_REFUSALS or n % REFUSAL_LOG_EVERY == 0:
            log.warning("refused %s #%d from %s: %s", kind, n, source, exc)

    def _emit(self, event: dict) -> None:
        for fn in list(self.listeners):
            fn(event)

    def view(self, station: str) -> StationView:
        with self._lock:
            if station not in self.stations:
                if len(self.stations) >= MAX_STATIONS:
                    raise RefusedError(f"station {station!r} is one more than the {MAX_STATIONS} stations this "
                                       f"dashboard shows; give it its own dashboard (--stations PATTERN)", "station")
                self.stations[station] = StationView(check_station_id(station),
                                                     signing=station in self.signing_keys,
                                                     alarms=AlarmBook(station, silent_s=self.silent_s),
                                                     scale_mm=self.scale_mm)
            return self.stations[station]

    def _check_signed(self, station: str, obj: dict, kind: str, blob: bytes = b"") -> None:
        """With the station's key: refuse what it did not sign (a forged part or status from another peer)."""
        key = self.signing_keys.get(station)
        if key is None:
            return
        problem = verify(obj, key, blob)
        if problem is not None:
            raise SignatureError(f"{kind} from station {station!r} is {problem}: this host has the station's key "
                                 f"(--keys) and takes only what the station signed with it", f"{kind} {problem}")

    @staticmethod
    def _station_of(key) -> str:
        station = station_of(key)
        if station is None:
            raise PayloadError(f"key {str(key)!r} is not a station key (stripeline/<station>/...)")
        return station

    # ---- handlers ----

    def _on_part(self, sample) -> None:
        station = self._station_of(sample.key_expr)
        part = parse_part(sample.payload.to_bytes(), station)
        self._check_signed(station, part, "part")
        v = self.view(station)
        gap_from = None
        with self._lock:
            self._new_store(v, part)
            if v.last_seq and part["seq"] > v.last_seq + 1:
                gap_from = v.last_seq
            first = not v.caught_up
        self._take(v, part)
        if gap_from is not None:
            self.fetch_since(v.station, gap_from)
        if first:
            # heard live before the history came in: fetch the recent past too (each seq is taken once)
            threading.Thread(target=self._catch_up, args=(v.station,), daemon=True).start()

    @staticmethod
    def _new_store(v: StationView, part: dict) -> None:
        """A live part from a new daemon run, measured after everything here, with a seq at or below the newest:
        the station's store started again from seq 1, so gap filling starts again too."""
        boot = part.get("boot_id")
        if (boot is not None and v.boot_id is not None and boot != v.boot_id and part["seq"] <= v.last_seq
                and part["t"] > v.last_t):
            v.seqs.clear()
            v.last_seq = 0

    def _take(self, v: StationView, part: dict) -> bool:
        with self._lock:
            seq, ident = part["seq"], part_identity(part)
            if ident in v.seen:
                return False
            v.seen[ident] = None
            while len(v.seen) > SEEN_PARTS:    # bounded on a long-running dashboard: the oldest are forgotten
                v.seen.popitem(last=False)
            v.seqs.add(seq)
            v.last_seq = max(v.last_seq, seq)
            if len(v.seqs) > SEEN_PARTS:
                v.seqs = {s for s in v.seqs if s > v.last_seq - SEEN_PARTS // 2}
            if part["t"] >= v.last_t:
                v.last_t, v.boot_id = part["t"], part.get("boot_id", v.boot_id)
            v.parts.append(part)
            name = part["class"]
            v.counts[name if name in v.counts or len(v.counts) < MAX_CLASSES else OTHER_CLASS] += 1
            v.decisions[part["decision"]] += 1
            for flag in PART_FLAGS:     # a reason string (proto/zenoh.md `part`); an empty one is still the flag
                if isinstance(part.get(flag), str):
                    v.flags[flag] += 1
        self._emit({"type": "part", "station": v.station, "part": part, "signing": v.signing})
        return True

    def fetch_since(self, station: str, since: int, limit: int = 1000) -> int:
        """Fill in parts after `since` from the station's store; returns how many were new here."""
        taken = 0
        try:
            key = StationKeys(station).parts(since=since, limit=limit)
            for reply in self.session.get(key, timeout=5.0):
                if reply.ok is None:
                    continue
                try:
                    parts = parse_parts_reply(reply.ok.payload.to_bytes(), station)
                    for part in parts:
                        self._check_signed(station, part, "part")
                    v = self.view(station)
                except SignatureError as exc:
                    self._refuse(exc.kind, key, exc)
                    continue
                except PayloadError as exc:
                    self._refuse("parts", key, exc)
                    continue
                for part in sorted(parts, key=lambda p: p["seq"]):
                    taken += self._take(v, part)
        except zenoh.ZError as exc:
            log.warning("history query to %s failed: %s", station, exc)
        return taken

    def _decode_heightmap(self, sample, kind: str) -> tuple[str, HeightMap, dict]:
        station = self._station_of(sample.key_expr)
        if sample.attachment is None:
            raise PayloadError("height map sample has no attachment; it must carry {\"seq\", \"id\", \"shape\", \"dtype\"}",
                               "attachment")
        meta = parse_heightmap_attachment(sample.attachment.to_bytes())
        payload = sample.payload.to_bytes()
        self._check_signed(station, meta, kind, payload)
        cells = decode_heightmap(meta, payload)
        meta.pop("sig", None)
        # the part's seen range (for its caption) and the station's fixed colour scale the picture is drawn with
        lo, hi = finite_range(cells)
        meta["min_mm"], meta["max_mm"] = lo, hi
        meta["scale_mm"] = list(self.view(station).scale_mm)
        return station, HeightMap(meta["shape"][0], meta["shape"][1], cells, lo, hi), meta

    def fetch_limits(self, station: str) -> dict | None:
        """The recipe's limits from the station's `config` reply (`limits`: {measurement: [min, max]}, a bound
        null when the recipe sets none), for the trend charts; None when the station sends none."""
        try:
            for reply in self.session.get(StationKeys(station).config, timeout=5.0):
                if reply.ok is None:
                    continue
                try:
                    limits = parse_limits(reply.ok.payload.to_bytes())
                except PayloadError as exc:
                    self._refuse("config", station, exc)
                    return None
                if limits is None:
                    return None
                v = self.view(station)
                with self._lock:
                    v.limits = limits
                    v.scale_mm = recipe_scale(limits, self.scale_mm)
                    for meta in (v.hm_meta, v.colour_meta):
                        if meta is not None:
                            meta["scale_mm"] = list(v.scale_mm)
                self._emit({"type": "limits", "station": station, "limits": limits, "scale_mm": list(v.scale_mm)})
                return limits
        except zenoh.ZError as exc:
            log.warning("config query to %s failed: %s", station, exc)
        return None

    def history(self, station: str, *, max_parts: int = 100_000, page: int = 5000) -> list[dict]:
        """Every stored part the station's `parts` queryable gives (oldest first), at most `max_parts`, in pages
        of `page`; each checked as live parts are (and signed, with the station's key)."""
        out: list[dict] = []
        since = 0
        while len(out) < max_parts:
            got: list[dict] = []
            key = StationKeys(station).parts(since=since, limit=min(page, max_parts - len(out)))
            try:
                for reply in self.session.get(key, timeout=10.0):
                    if reply.ok is None:
                        continue
                    parts = parse_parts_reply(reply.ok.payload.to_bytes(), station)
                    for part in parts:
                        self._check_signed(station, part, "part")
                    got = sorted(parts, key=lambda p: p["seq"])
                    break
            except zenoh.ZError as exc:
                raise StripelineError(f"the history query to station {station} failed ({exc}); is it reachable?") from None
            out += got
            if len(got) < page:
                break
            since = got[-1]["seq"]
        return out

    def _on_heightmap(self, sample) -> None:
        station, hm, meta = self._decode_heightmap(sample, "heightmap")
        v = self.view(station)
        with self._lock:
            v.heightmap, v.hm_meta = hm, meta
        self._emit({"type": "heightmap", "station": v.station, "meta": meta})

    def _on_colour_heightmap(self, sample) -> None:
        station, hm, meta = self._decode_heightmap(sample, "colour heightmap")
        v = self.view(station)
        with self._lock:
            v.colour_heightmap, v.colour_meta = hm, meta
        self._emit({"type": "colour_heightmap", "station": v.station, "meta": meta})

    def _on_frame(self, sample) -> None:
        station = self._station_of(sample.key_expr)
        if sample.attachment is None:
            raise PayloadError("frame sample has no attachment; it must carry {\"t\", \"encoder\", \"shape\", "
                               "\"format\"} (proto/stripeline/proto/frame.py)", "attachment")
        meta = parse_frame_attachment(sample.attachment.to_bytes())
        png = check_frame_png(meta, sample.payload.to_bytes())
        self._check_signed(station, meta, "frame", png)
        meta.pop("sig", None)
        v = self.view(station)
        with self._lock:
            v.frame_png, v.frame_meta = png, meta
        self._emit({"type": "frame", "station": v.station, "meta": meta})

    def _on_alarm(self, sample) -> None:
        station = self._station_of(sample.key_expr)
        change = payloads.parse_alarm(sample.payload.to_bytes(), station)
        self._check_signed(station, change, "alarm")
        self._take_alarm(self.view(station), change)

    def _take_alarm(self, v: StationView, change: dict) -> None:
        with self._lock:
            alarm = v.alarms.take(change)
            overflow = v.alarms.overflow
        if alarm is None:
            self._refuse("alarm", v.station, RefusedError(f"station {v.station} has more than {overflow} alarms "
                                                          f"active; this one is counted, not shown", "id"))
            return
        self._emit({"type": "alarm", "station": v.station, "alarm": alarm})

    def _tick_loop(self) -> None:
        # the host's own rule: a station heard before that sends no status for silent_s has gone silent
        while not self._ticking.wait(0.5):
            now = time.time()
            with self._lock:
                views = list(self.stations.values())
            for v in views:
                with self._lock:
                    change = v.alarms.silent(now, v.heard_t)
                if change is not None:
                    self._emit({"type": "alarm", "station": v.station, "alarm": change})

    def _on_status(self, sample) -> None:
        station = self._station_of(sample.key_expr)
        status = parse_status(sample.payload.to_bytes(), station)
        self._check_signed(station, status, "status")
        status.pop("sig", None)
        mcu_faults = _mcu_faults(status.get("mcu"))
        if mcu_faults is not None:
            status["mcu_faults"] = mcu_faults    # the latched byte by name (proto.uart.constants), not raw hex
        v = self.view(station)
        with self._lock:
            first = not v.last_status
            v.last_status, v.last_status_t = status, time.time()
            v.heard_t = v.last_status_t
            if not v.alive:
                v.alive = True  # status is proof of life even if the token event is still on its way
            if "belt_speed_mm_s" in status:
                v.speed.append([status["t"], status["belt_speed_mm_s"]])
            back = v.alarms.silent(v.heard_t, v.heard_t)    # it speaks again: silent cleared
            # alarms raised before this host listened come with the status (`alarms`: the active ones)
            known = set(v.alarms.active)
        self._emit({"type": "status", "station": v.station, "status": status, "online": v.online,
                    "signing": v.signing})
        if back is not None:
            self._emit({"type": "alarm", "station": v.station, "alarm": back})
        for alarm in status.get("alarms") or []:
            try:
                STATUS_ALARM.check(alarm)       # each as in proto.payloads.ALARM (the status schema passes them on)
            except PayloadError as exc:
                self._refuse("status", sample.key_expr, exc)
                continue
            if alarm["id"] not in known and alarm["state"] == "raised" and not v.alarms.stale(alarm["id"], status["t"]):
                self._take_alarm(v, {**alarm, "t": status["t"]})
        if first:
            threading.Thread(target=self.fetch_limits, args=(v.station,), daemon=True).start()

    def _on_alive(self, sample) -> None:
        v = self.view(self._station_of(sample.key_expr))
        up = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            v.alive = up
            if not up:
                v.last_status_t = 0.0
        self._emit({"type": "alive", "station": v.station, "online": up})
        if up:
            # (re)appeared: catch up on what it measured while we could not hear it
            threading.Thread(target=self._catch_up, args=(v.station,), daemon=True).start()

    def _catch_up(self, station: str) -> None:
        v = self.view(station)
        with self._lock:
            first, v.caught_up = not v.caught_up, True
            since = v.resume_from()
        if first:
            # first sight: the recent history, not the station's whole life
            key = StationKeys(station).part_last
            try:
                for reply in self.session.get(key, timeout=5.0):
                    if reply.ok is not None:
                        last = parse_part(reply.ok.payload.to_bytes(), station)
                        self._check_signed(station, last, "part")
                        since = max(0, last["seq"] - RECENT)
            except zenoh.ZError:
                return
            except SignatureError as exc:
                self._refuse(exc.kind, key, exc)
                return
            except PayloadError as exc:
                self._refuse("part", key, exc)
                return
        self.fetch_since(station, since)

    # ---- commands ----

    def command(self, station: str, name: str, token: str = "", *, extra: dict | None = None) -> dict:
        """Send cmd/<name> with the token (and the request's `extra` fields, e.g. recipe) to one station;
        returns the station's reply (ok or refusal) as a dict."""
        if name not in COMMANDS:
            return {"ok": False, "error": f"unknown command {name!r}; use {', '.join(COMMANDS)}"}
        body = json.dumps({**(extra or {}), "token": token})
        try:
            key = StationKeys(station).cmd(name)
        except StripelineError as exc:  # a station id from a web request: not necessarily a valid one
            return {"ok": False, "error": str(exc)}
        try:
            for reply in self.session.get(key, payload=body, timeout=5.0):
                sample = reply.ok if reply.ok is not None else reply.err
                try:
                    return parse_command_reply(sample.payload.to_bytes())
                except PayloadError as exc:
                    self._refuse("cmd", key, exc)
                    return {"ok": False, "error": f"the station's reply was not understood: {exc}"}
        except zenoh.ZError as exc:
            return {"ok": False, "error": f"command not delivered: {exc}"}
        return {"ok": False, "error": f"station {station} did not answer (offline?)"}

    def snapshot(self) -> dict:
        with self._lock:
            return {"stations": [v.summary() for v in sorted(self.stations.values(), key=lambda v: v.station)],
                    "refused": dict(self.refused), "last_refusal": self.last_refusal, "scale_mm": list(self.scale_mm)}


MAX_LIMITS = 64


def parse_limits(data: bytes) -> dict | None:
    """A `config` reply -> its recipe `limits` ({name: [min, max]}, finite numbers or null), checked; None when the
    station sends no limits (an older station)."""
    try:
        config = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise PayloadError("config reply is not JSON text; check that the station runs the same stripeline version") from None
    limits = config.get("limits") if isinstance(config, dict) else None
    if limits is None:
        return None
    if not isinstance(limits, dict) or len(limits) > MAX_LIMITS:
        raise PayloadError(f"config reply: 'limits' must be an object of at most {MAX_LIMITS} measurements", "limits")
    out = {}
    for name, bounds in limits.items():
        ok = (isinstance(name, str) and len(name) <= 64 and isinstance(bounds, list) and len(bounds) == 2
              and all(b is None or (isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b))
                      for b in bounds))
        if not ok:
            raise PayloadError(f"config reply: limits[{str(name)[:64]!r}] must be [min, max], each a finite number or "
                               f"null, got {str(bounds)[:60]}", "limits")
        out[name] = [None if b is None else float(b) for b in bounds]
    return out


def _mcu_faults(mcu) -> list[str] | None:
    """The names of the MCU's latched faults from a status sample's `mcu` object; None when it has none."""
    if not isinstance(mcu, dict) or mcu.get("faults_latched") is None:
        return None
    try:
        return fault_names(mcu["faults_latched"])
    except ValueError as exc:
        return [f"unreadable: {exc}"]

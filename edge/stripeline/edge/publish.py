"""Zenoh side of the edge (proto/zenoh.md): parts out, stored first; the station's status, queryables, commands."""

from __future__ import annotations

import collections
import hmac
import json
import logging
import re
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
import zenoh

from stripeline.proto.keys import StationKeys
from stripeline.proto.payloads import MAX_MESSAGE_BYTES, MAX_PARTS_REPLY
from stripeline.proto.ratelimit import RateLimiter
from stripeline.proto.signing import signed

from .daemon.sensor_view import SensorView
from .errors import StripelineError
from .priority import set_thread_nice

from .store import PartStore, StoredPart

log = logging.getLogger(__name__)

JSON = zenoh.Encoding.APPLICATION_JSON
OCTETS = zenoh.Encoding.APPLICATION_OCTET_STREAM
# cmd/recipe takes a recipe's name in the station's recipe folder, never a path: a path would let a caller
# probe the station's disk (whether a file exists, whether it parses)
# Commands the station answers, all callers together (a Zenoh query does not say who sent it): a token guessed
# at this pace takes forever, and a flood cannot keep the command thread busy. Refusals say when to retry.
COMMAND_RATE, COMMAND_BURST = 5.0, 20          # commands a second, and at once
FAILURE_RATE, FAILURE_BURST = 0.2, 10          # wrong or missing tokens a second (12 a minute), and at once
RECIPE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}(\.toml)?")


class _ZenohSide:
    """What both halves share: their threads (named pub-<station>-<what>), queryables served by their own
    thread, and undeclaring everything on close."""

    JOINED = ()   # names of the threads close() waits for (the queryable servers end with their queryables)

    def __init__(self, session: zenoh.Session, station: str) -> None:
        self.session = session
        self.station = station
        self.keys = StationKeys(station)
        self._stop = threading.Event()
        self._threads: dict[str, threading.Thread] = {}
        self._declared: list = []

    def _spawn(self, name: str, target, *args) -> None:
        t = threading.Thread(target=target, args=args, name=f"pub-{self.station}-{name}", daemon=True)
        t.start()
        self._threads[name] = t

    def _queryable(self, name: str, key: str, handler) -> None:
        qbl = self.session.declare_queryable(key)     # channel, served by our own thread (callbacks must not block)
        self._declared.append(qbl)
        self._spawn(f"q-{name}", self._serve, qbl, handler)

    def _serve(self, qbl, handler) -> None:
        for query in qbl:               # ends when the queryable or the session is closed
            with query:                 # leaving the block sends the final reply
                try:
                    handler(query)
                except zenoh.ZError as exc:
                    log.warning("query %s failed: %s", query.selector, exc)
                except Exception as exc:  # a bad request must not kill the server thread
                    log.exception("query %s raised", query.selector)
                    query.reply_err(json.dumps({"ok": False, "error": f"internal error: {exc}"}))

    def _close(self) -> None:
        self._stop.set()
        for name in self.JOINED:
            if name in self._threads:
                self._threads[name].join(timeout=3)
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except zenoh.ZError:
                pass  # already gone with the session


# ---- parts out ----------------------------------------------------------------------------------

class PartPublisher(_ZenohSide):
    """The station's parts. They go out from the store, in seq order, only while someone (a subscriber or a
    router) matches `part`; otherwise they wait in the store and go out when one appears. Also the live
    profiles (which may drop) and the parts' history (`part/last`, `parts?since=SEQ`)."""

    JOINED = ("flush",)
    # notify() waits at most this long for the flusher to have sent what was stored before it (a hand-off: the
    # caller, the processing thread, lets go of the interpreter, which the flusher would otherwise get only at the
    # next switch interval, 5 ms, while processing runs on: issue 16's part latency). Bounded: a blocked Zenoh
    # (congestion control BLOCK) keeps the parts in the store, and processing goes on after it.
    HANDOFF_S = 0.02

    def __init__(self, session: zenoh.Session, station: str, store: PartStore, *, key: bytes | None = None,
                 nice: int = 0) -> None:
        super().__init__(session, station)
        self.store = store
        self.key = key            # signs every part record and height map (proto.signing); None: unsigned
        self.nice = int(nice)     # the flusher thread's nice value (the processing thread's: notify() waits for it)
        self._wake = threading.Event()
        # notify()'s hand-off: parts asked for so far, and of them the ones the flusher has looked for in the store
        # and sent (a pass that began after the ask has seen every part stored before it)
        self._flushed = threading.Condition()
        self._asked = 0
        self._done = 0
        self.handoffs_timed_out = 0
        self._colour_views: collections.OrderedDict[int, list] = collections.OrderedDict()
        self._colour_lock = threading.Lock()
        self.colour_views_dropped = 0
        self.published = 0
        self.publish_errors = 0

    def start(self) -> "PartPublisher":
        s, k = self.session, self.keys
        block = zenoh.CongestionControl.BLOCK
        self._part_pub = s.declare_publisher(k.part, congestion_control=block, encoding=JSON)
        self._hm_pub = s.declare_publisher(k.heightmap, congestion_control=block, encoding=OCTETS)
        # the colour head's view of each part (issue 14): live views, not stored, so they may drop
        drop = zenoh.CongestionControl.DROP
        self._colour_hm_pub = s.declare_publisher(k.colour_heightmap, congestion_control=drop, encoding=OCTETS)
        self._colour_cloud_pub = s.declare_publisher(k.colour_cloud, congestion_control=drop, encoding=OCTETS)
        self._declared += [self._colour_hm_pub, self._colour_cloud_pub]
        # live profiles may drop: the dashboard wants the newest, never a backlog
        self._profile_pub = s.declare_publisher(k.profile, congestion_control=zenoh.CongestionControl.DROP,
                                                encoding=OCTETS, express=True)
        # a matching listener wakes the flusher when a subscriber or router appears
        self._matching = self._part_pub.declare_matching_listener(lambda status: self._wake.set())
        # the live sensor view (daemon/sensor_view.py): the newest frame only, so it may drop too
        self._frame_pub = s.declare_publisher(k.frame, congestion_control=zenoh.CongestionControl.DROP,
                                              encoding=OCTETS, express=True)
        self._declared += [self._part_pub, self._hm_pub, self._profile_pub, self._matching, self._frame_pub]
        self.sensor_view = SensorView(lambda png, att: self._frame_pub.put(png, attachment=att), key=self.key).start()
        self._queryable("part/last", k.part_last, self._q_last)
        self._queryable("parts", k.parts(), self._q_since)
        self._spawn("flush", self._flush_loop)
        self._wake.set()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake.set()      # the flusher sees the stop now, not at its next timeout
        if hasattr(self, "sensor_view"):
            self.sensor_view.close()
        self._close()

    def notify(self) -> None:
        """A part was stored: send it (and anything still waiting) as soon as someone listens. While someone
        does, returns once the flusher has sent it (at most HANDOFF_S; `handoffs_timed_out` counts the waits
        that ran out, the part then goes out with the flusher's next pass)."""
        with self._flushed:
            self._asked += 1
            ask = self._asked
        self._wake.set()
        if self._stop.is_set() or not self.has_subscribers:
            return
        with self._flushed:
            if not self._flushed.wait_for(lambda: self._done >= ask, timeout=self.HANDOFF_S):
                self.handoffs_timed_out += 1

    @property
    def has_subscribers(self) -> bool:
        return bool(self._part_pub.matching_status.matching)

    def delivery(self) -> dict:
        """The status sample's delivery fields: parts stored but not yet delivered, sent, failed sends."""
        return {"pending": self.store.pending_count(), "published": self.published,
                "publish_errors": self.publish_errors}

    def publish_profile(self, encoder: int, profile: np.ndarray) -> None:
        profile = np.ascontiguousarray(profile, dtype="<f4")
        self._profile_pub.put(profile.tobytes(), attachment=json.dumps(
            {"encoder": int(encoder), "shape": list(profile.shape), "dtype": profile.dtype.str}))

    def offer_frame(self, image: np.ndarray, encoder: int, profile=None) -> bool:
        """A processed camera frame for the live sensor view: taken at most every 0.5 s, and only while someone
        listens on `frame` (the PNG costs a few ms); True when taken."""
        if not self._frame_pub.matching_status.matching:
            return False
        return self.sensor_view.offer(image, encoder, profile)

    COLOUR_VIEWS = 64      # colour views of parts not yet sent, kept at most (the oldest go: colour_views_dropped)

    def publish_colour(self, record: dict, shot) -> None:
        """The colour head's height map and decimated cloud of the stored part `record` (its seq and id), signed
        like the laser's height map (proto/zenoh.md colour/heightmap, colour/cloud). They go out with the part,
        just before its sample, when someone listens; they are not stored (a live view: none in `parts?since`)."""
        ids = {"seq": record["seq"], "id": record["id"]}
        views = []
        if shot.heightmap is not None:
            cells = np.ascontiguousarray(shot.heightmap, dtype="<f4").tobytes()
            meta = {**(shot.hm_meta or {}), **ids, "shape": list(shot.heightmap.shape), "dtype": "<f4"}
            views.append((self._colour_hm_pub, cells, json.dumps(signed(meta, self.key, cells))))
        if shot.cloud is not None:
            cloud = np.ascontiguousarray(shot.cloud, dtype="<f4").reshape(-1, 3)
            meta = {**ids, "shape": list(cloud.shape), "dtype": "<f4",
                    "frame": "belt-fixed map frame (docs/laser.md)", "decimated_from": int(shot.points)}
            views.append((self._colour_cloud_pub, cloud.tobytes(), json.dumps(signed(meta, self.key, cloud.tobytes()))))
        with self._colour_lock:
            self._colour_views[record["seq"]] = views
            while len(self._colour_views) > self.COLOUR_VIEWS:
                self._colour_views.popitem(last=False)
                self.colour_views_dropped += 1

    def _flush_loop(self) -> None:
        why = set_thread_nice(self.nice)
        if why is not None:
            log.warning("the part flusher's nice value %d not applied (%s)", self.nice, why)
        while not self._stop.is_set():
            self._wake.wait(timeout=1.0)
            self._wake.clear()
            if self._stop.is_set():
                break
            with self._flushed:
                asked = self._asked        # every part asked for by now is in the store before the query below
            try:
                while self.has_subscribers and not self._stop.is_set():
                    batch = self.store.pending(limit=64)
                    if not batch:
                        with self._flushed:
                            self._done = asked
                            self._flushed.notify_all()
                        break
                    for part in batch:
                        self._send(part)
            except zenoh.ZError as exc:
                self.publish_errors += 1
                log.warning("publishing parts failed (%s); they stay in the store and are retried", exc)
                time.sleep(0.2)

    def _send(self, part: StoredPart) -> None:
        with self._colour_lock:
            views = self._colour_views.pop(part.seq, ())
        for pub, blob, attachment in views:       # the colour head's view of the part, just before it
            pub.put(blob, attachment=attachment)
        if part.heightmap is not None:
            cells = part.heightmap.tobytes()
            self._hm_pub.put(cells, attachment=json.dumps(signed(part.hm_meta, self.key, cells)))
        self._part_pub.put(json.dumps(self.signed(part.record)))
        self.store.mark_delivered(part.seq)
        self.published += 1

    def signed(self, record: dict) -> dict:
        return signed(record, self.key)

    def _q_last(self, query) -> None:
        part = self.store.last(with_heightmap=False)
        if part is None:
            query.reply_err(json.dumps({"ok": False, "error": "no part measured yet"}))
        else:
            _reply(query, self.signed(part.record))

    def _q_since(self, query) -> None:
        params = _params(query)
        since = _whole(params.get("since", "0"), 0, 2 ** 63 - 1)
        limit = _whole(params.get("limit", "1000"), 1, MAX_PARTS_REPLY)
        if since is None or limit is None:
            query.reply_err(json.dumps({"ok": False, "error": f"parts?since=SEQ;limit=N needs since a whole number "
                                                              f">= 0 and limit a whole number 1..{MAX_PARTS_REPLY}, "
                                                              f"e.g. parts?since=12;limit=100"}))
            return
        _reply(query, [self.signed(p.record) for p in self.store.since(since, limit)])


# ---- the station's status and commands ----------------------------------------------------------

class StationServer(_ZenohSide):
    """The station itself on Zenoh: its liveliness token, `status` every `status_period` s (the daemon's
    fields and `parts`' delivery figures), the `config` and `calibration` queryables, and the commands.

    `commands` maps "start" / "stop" / "recipe" to callables taking the request dict and returning a reply
    dict; each is served only with the station's token.
    """

    JOINED = ("status",)

    def __init__(self, session: zenoh.Session, station: str, parts: PartPublisher, *, token: str,
                 config: Callable[[], dict], calibration: Callable[[], dict | None],
                 status: Callable[[], dict], commands: dict[str, Callable[[dict], dict]],
                 status_period: float = 0.5, recipe_dir: Path | None = None,
                 command_rate: float = COMMAND_RATE, command_burst: int = COMMAND_BURST,
                 failure_rate: float = FAILURE_RATE, failure_burst: int = FAILURE_BURST) -> None:
        super().__init__(session, station)
        self._limit = RateLimiter(command_rate, command_burst)
        self._failures = RateLimiter(failure_rate, failure_burst)
        self.parts = parts
        self._token = token
        self._recipe_dir = None if recipe_dir is None else Path(recipe_dir)
        self._config = config
        self._calibration = calibration
        self._status = status
        self._commands = commands
        self._status_period = status_period

    def start(self) -> "StationServer":
        s, k = self.session, self.keys
        self._status_pub = s.declare_publisher(k.status, congestion_control=zenoh.CongestionControl.BLOCK,
                                               encoding=JSON)
        self._alarm_pub = s.declare_publisher(k.alarm, congestion_control=zenoh.CongestionControl.BLOCK,
                                              encoding=JSON)
        self._declared += [self._status_pub, self._alarm_pub]
        self._queryable("config", k.config, lambda query: _reply(query, self._config()))
        self._queryable("calibration", k.calibration, self._q_calibration)
        for name in self._commands:
            self._queryable(f"cmd/{name}", k.cmd(name), self._q_cmd)
        self._declared.append(s.liveliness().declare_token(k.alive))
        self._spawn("status", self._status_loop)
        return self

    def close(self) -> None:
        self._close()

    def _status_loop(self) -> None:
        while not self._stop.wait(self._status_period):
            try:
                status = dict(self._status())
                status.update(station=self.station, t=time.time(), **self.parts.delivery())
                self._status_pub.put(json.dumps(self.parts.signed(status)))
            except Exception as exc:  # one bad tick (a closing store, a status bug) must not end the telemetry
                log.warning("status publish failed: %r", exc)

    def publish_alarm(self, change: dict) -> None:
        """One alarm raised or cleared (daemon/alarms.py) on `alarm`, signed like status."""
        self._alarm_pub.put(json.dumps(self.parts.signed({"station": self.station, **change})))

    def _q_calibration(self, query) -> None:
        calib = self._calibration()
        if calib is None:
            query.reply_err(json.dumps({"ok": False, "error": "this station has no calibration loaded"}))
        else:
            _reply(query, calib)

    def _q_cmd(self, query) -> None:
        name = str(query.key_expr).rsplit("/", 1)[-1]
        for limiter, what in ((self._failures, "wrong tokens"), (self._limit, "commands")):
            if not (limiter.allowed("all") if limiter is self._failures else limiter.take("all")):
                query.reply_err(json.dumps({"ok": False, "command": name, "error":
                                            f"busy: too many {what} at this station; retry in "
                                            f"{limiter.retry_after('all')} s"}))
                return
        request = {}
        if query.payload is not None:
            raw = query.payload.to_bytes()
            try:
                if len(raw) > MAX_MESSAGE_BYTES:
                    raise ValueError("too long")
                request = json.loads(raw.decode("utf-8") or "{}")
            except (ValueError, RecursionError):   # not UTF-8, not JSON, too long or too deep
                query.reply_err(json.dumps({"ok": False, "error": "command payload must be JSON, e.g. {\"token\": \"...\"}"}))
                return
        if not isinstance(request, dict):
            query.reply_err(json.dumps({"ok": False, "error": "command payload must be a JSON object"}))
            return
        token = str(request.get("token") or _params(query).get("token") or "")
        # compare_digest: no timing side channel on the token
        if not self._token or not hmac.compare_digest(token.encode(), self._token.encode()):
            self._failures.take("all")
            why = "no token given" if not token else "wrong token"
            query.reply_err(json.dumps({"ok": False, "command": name, "auth_failed": True,
                                        "error": f"refused: {why}; commands need the station's token (station config [zenoh] token)"}))
            return
        if name == "recipe":
            request, problem = self._recipe_request(request)
            if problem is not None:
                query.reply_err(json.dumps({"ok": False, "command": name, "error": problem}))
                return
        try:
            result = self._commands[name](request)
        except StripelineError as exc:
            if name == "recipe":
                # the same words whatever went wrong: the reply must not tell what is on the station's disk
                log.warning("cmd/recipe %s failed: %s", request.get("recipe"), exc)
                exc = self._recipe_refusal(request.get("name"))
            query.reply_err(json.dumps({"ok": False, "command": name, "error": str(exc)}))
            return
        _reply(query, {"ok": True, "command": name, **(result or {})})


    def _recipe_refusal(self, name) -> str:
        return (f"cmd/recipe: no loadable recipe named {str(name)[:64]!r} in this station's recipe folder; "
                f"give the name of a recipe file there (e.g. {{\"recipe\": \"default\"}}); the station's log says why")

    def _recipe_request(self, request: dict) -> tuple[dict, str | None]:
        """cmd/recipe's {"recipe": NAME} -> the request with the recipe's path in the recipe folder, or why not."""
        name = request.get("recipe")
        if not isinstance(name, str) or not RECIPE_NAME.fullmatch(name):
            return request, self._recipe_refusal(name)
        if self._recipe_dir is None:
            return request, "cmd/recipe: this station has no recipe folder (station.toml 'recipe' names a recipe file)"
        file = name if name.endswith(".toml") else name + ".toml"
        return {**request, "recipe": str(self._recipe_dir / file), "name": name}, None


def _whole(text: str, lo: int, hi: int) -> int | None:
    """A selector parameter as a whole number in lo..hi, else None."""
    if not isinstance(text, str) or not re.fullmatch(r"[0-9]{1,19}", text):
        return None
    value = int(text)
    return value if lo <= value <= hi else None


def _reply(query, obj) -> None:
    query.reply(query.key_expr, json.dumps(obj), encoding=JSON)


def _params(query) -> dict:
    text = str(query.parameters or "")
    out = {}
    for item in text.split(";"):
        if not item:
            continue
        k, _, v = item.partition("=")
        out[k] = v
    return out

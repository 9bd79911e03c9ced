"""`stripeline host web`: an aiohttp server with the live dashboard page, fed over server-sent events.

The web rules (bind, Host, Origin, CSRF, headers) are in guard.py, the rate limits in proto/ratelimit.py;
docs/security.md says why each is there."""

from __future__ import annotations

import asyncio
import json
import logging
from importlib import resources

from aiohttp import web

from stripeline.proto.errors import StripelineError
from stripeline.proto.keys import COMMANDS, check_station_id
from stripeline.proto.ratelimit import RateLimiter

from .guard import CSRF_HEADER, HEADERS, WebOptions, allowed_hosts, exposure, host_name, same_origin
from .export import parts_csv
from .model import HostModel
from .picture import colorscale_png, heightmap_png, surface

log = logging.getLogger(__name__)

MAX_BODY = 16 * 1024          # one command's JSON body (a token and a recipe name)
MAX_TOKEN = 1024
# the fields a command's body may carry, per command (anything else is refused, never passed on)
BODY_FIELDS = {"start": ("token",), "stop": ("token",), "recipe": ("token", "recipe")}
JS, CSS = "application/javascript", "text/css"
# the page's own files and the bundled libraries (vendor/README.md: versions, sources, licences); nothing else
STATIC = {"dashboard.js": JS, "dashboard.css": CSS, "charts.js": JS, "view3d.js": JS,
          "vendor/three.module.min.js": JS, "vendor/OrbitControls.js": JS, "vendor/uPlot.iife.min.js": JS,
          "vendor/uPlot.min.css": CSS, "vendor/LICENSE-three.txt": "text/plain", "vendor/LICENSE-uplot.txt": "text/plain"}
HEADS = ("laser", "colour")   # issue 14: the part's height map from either head
MAX_EVENT_CLIENTS = 64        # open /events streams (browser tabs); more get 503 until one closes
# each CSV download asks the station's store for its whole history: a few a minute per client, 3 at once
DOWNLOAD_RATE, DOWNLOAD_BURST = 0.1, 3


def _error(status: int, message: str, **headers) -> web.Response:
    return web.json_response({"ok": False, "error": message}, status=status, headers=headers or None)


class Dashboard:
    """The web app around a HostModel; each SSE client gets its own asyncio queue."""

    def __init__(self, model: HostModel, *, host: str = "127.0.0.1", options: WebOptions = WebOptions()) -> None:
        self.model = model
        self.options = options
        self.hosts = allowed_hosts(host, options)
        self.commands = RateLimiter(options.command_rate, options.command_burst)
        self.auth_failures = RateLimiter(options.auth_failure_rate, options.auth_failure_burst)
        self.downloads = RateLimiter(DOWNLOAD_RATE, DOWNLOAD_BURST)
        self.refused: dict[str, int] = {"host": 0, "origin": 0, "csrf": 0, "rate": 0, "request": 0}
        self._clients: set[asyncio.Queue] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        page = resources.files("stripeline.host")
        self._static = {name: (page.joinpath(*name.split("/")).read_bytes(), kind) for name, kind in STATIC.items()}
        self._index = page.joinpath("dashboard.html").read_text()
        self.app = web.Application(middlewares=[self._check_host], client_max_size=MAX_BODY)
        self.app.on_response_prepare.append(_security_headers)
        self.app.add_routes([
            web.get("/", self.index),
            *(web.get("/" + name, self.static) for name in STATIC),
            web.get("/api/state", self.state),
            web.get("/api/colorscale.png", self.colorscale),
            web.get("/api/{station}/heightmap.png", self.heightmap),
            web.get("/api/{station}/surface.json", self.surface),
            web.get("/api/{station}/frame.png", self.frame),
            web.get("/api/{station}/parts.csv", self.csv),
            web.post("/api/{station}/cmd/{name}", self.command),
            web.get("/events", self.events),
        ])
        self.app.on_startup.append(self._startup)
        self.app.on_shutdown.append(self._shutdown)

    async def _startup(self, app) -> None:
        self._loop = asyncio.get_running_loop()
        self.model.listeners.append(self._on_event)

    async def _shutdown(self, app) -> None:
        if self._on_event in self.model.listeners:
            self.model.listeners.remove(self._on_event)
        for q in list(self._clients):
            q.put_nowait(None)

    def _on_event(self, event: dict) -> None:
        # called from the model's Zenoh threads: hop onto the event loop
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        for q in list(self._clients):
            loop.call_soon_threadsafe(_offer, q, event)

    @web.middleware
    async def _check_host(self, request, handler):
        # DNS rebinding: a foreign name resolved to this address reaches us with that name in Host
        if host_name(request.headers.get("Host")) not in self.hosts:
            self.refused["host"] += 1
            return _error(421 if request.headers.get("Host") else 400,
                          f"this dashboard answers only to {', '.join(sorted(self.hosts))} in the Host header; "
                          f"add a name with --allow-host")
        return await handler(request)

    async def index(self, request) -> web.Response:
        return web.Response(text=self._index, content_type="text/html", headers={"Cache-Control": "no-store"})

    async def static(self, request) -> web.Response:
        body, kind = self._static[request.path.lstrip("/")]
        return web.Response(body=body, content_type=kind, headers={"Cache-Control": "no-store"})

    async def state(self, request) -> web.Response:
        # what the web rules refused since start (Host, Origin, CSRF, rate, bad requests), beside the model's
        return web.json_response({**self.model.snapshot(), "web_refused": dict(self.refused)})

    async def colorscale(self, request) -> web.Response:
        return web.Response(body=colorscale_png(), content_type="image/png")

    def _map(self, request):
        """(height map, its attachment, the station's colour scale) of the station's last part from the `head` the
        query names (laser by default)."""
        station, head = request.match_info["station"], request.query.get("head", "laser")
        if head not in HEADS:
            self.refused["request"] += 1
            raise web.HTTPBadRequest(text=f"head must be one of {', '.join(HEADS)}")
        v = self.model.stations.get(station)
        hm, meta = (None, None) if v is None else \
            (v.heightmap, v.hm_meta) if head == "laser" else (v.colour_heightmap, v.colour_meta)
        if hm is None:
            raise web.HTTPNotFound(text=f"no {head} height map from station {station[:64]} yet")
        return hm, meta, v.scale_mm

    async def heightmap(self, request) -> web.Response:
        hm, _, (lo, hi) = self._map(request)    # the recipe's, never the part's own range: a 2.5 mm part is drawn low
        png = await asyncio.to_thread(heightmap_png, hm.cells, hm.rows, hm.cols, lo, hi)
        return web.Response(body=png, content_type="image/png", headers={"Cache-Control": "no-store"})

    async def surface(self, request) -> web.Response:
        hm, meta, scale = self._map(request)
        body = await asyncio.to_thread(surface, hm.cells, hm.rows, hm.cols, meta.get("pitch_mm"))
        body.update(seq=meta.get("seq"), scale_mm=list(scale))
        return web.json_response(body, headers={"Cache-Control": "no-store"})

    async def frame(self, request) -> web.Response:
        station = request.match_info["station"]
        v = self.model.stations.get(station)
        if v is None or v.frame_png is None:
            raise web.HTTPNotFound(text=f"no camera frame from station {station[:64]} yet")
        # checked as a PNG of the attachment's size on arrival (proto.frame.check_frame_png)
        return web.Response(body=v.frame_png, content_type="image/png", headers={"Cache-Control": "no-store"})

    async def csv(self, request) -> web.Response:
        """The station's stored parts as CSV (the store export's columns), fetched from its `parts` queryable."""
        station, client = request.match_info["station"], request.remote or "?"
        try:
            check_station_id(station)
        except StripelineError as exc:
            self.refused["request"] += 1
            return _error(400, str(exc))
        if not self.downloads.take(client):
            return self._limited("history downloads", self.downloads, client)
        try:
            parts = await asyncio.to_thread(self.model.history, station)
        except StripelineError as exc:      # a reply that fails its schema or signature, or a failed query
            return _error(502, f"the station's history could not be fetched: {exc}")
        if not parts and station not in self.model.stations:
            return _error(404, f"station {station[:64]} is not heard here and has no history")
        body = await asyncio.to_thread(parts_csv, parts)
        return web.Response(text=body, content_type="text/csv", headers={
            "Cache-Control": "no-store", "Content-Disposition": f'attachment; filename="{station}-parts.csv"'})

    def _limited(self, what: str, limiter: RateLimiter, client: str) -> web.Response:
        self.refused["rate"] += 1
        return _error(429, f"too many {what} from {client}; wait and retry (limit {limiter.rate:g}/s, "
                           f"{limiter.burst} at once; stripeline host web --help)",
                      **{"Retry-After": str(limiter.retry_after(client))})

    def _forbidden(self, kind: str, client: str, message: str) -> web.Response:
        self.refused[kind] += 1
        self.auth_failures.take(client)     # a refused check counts as a failed attempt
        return _error(403, message)

    async def command(self, request) -> web.Response:
        """POST /api/<station>/cmd/<name>: one station, one known command, from this page only, rate limited."""
        client = request.remote or "?"
        if not self.auth_failures.allowed(client):
            return self._limited("refused attempts", self.auth_failures, client)
        if not self.commands.take(client):
            return self._limited("commands", self.commands, client)
        origin = request.headers.get("Origin")
        if origin is not None and not same_origin(origin, request.scheme, request.headers.get("Host", "")):
            return self._forbidden("origin", client, f"commands are taken from this dashboard's own page only, "
                                                     f"not from {origin[:100]!r}")
        if request.content_type != "application/json" or not request.headers.get(CSRF_HEADER):
            return self._forbidden("csrf", client, f"a command needs Content-Type: application/json and the "
                                                   f"{CSRF_HEADER} header (the dashboard page sends both)")
        station, name = request.match_info["station"], request.match_info["name"]
        try:
            check_station_id(station)   # one station: no * or ** or $* reaching every station's cmd key
        except StripelineError as exc:
            self.refused["request"] += 1
            return _error(400, f"{exc}; a command goes to one station")
        if name not in COMMANDS:
            self.refused["request"] += 1
            return _error(404, f"unknown command {name[:40]!r}; use {', '.join(COMMANDS)}")
        body, problem = _command_body(await request.read(), name)
        if problem is not None:
            self.refused["request"] += 1
            return _error(400, problem)
        token = body.pop("token", "")
        reply = await asyncio.to_thread(self.model.command, station, name, token, extra=body)
        if reply.get("auth_failed"):
            self.auth_failures.take(client)
        return web.json_response(reply, status=200 if reply.get("ok") else 403)

    async def events(self, request) -> web.StreamResponse:
        if len(self._clients) >= MAX_EVENT_CLIENTS:
            self.refused["rate"] += 1
            return _error(503, f"{MAX_EVENT_CLIENTS} dashboard pages are already open; close one and reload",
                          **{"Retry-After": "5"})
        resp = web.StreamResponse(headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache"})
        await resp.prepare(request)
        q: asyncio.Queue = asyncio.Queue(maxsize=1000)
        self._clients.add(q)
        try:
            await resp.write(f"event: state\ndata: {json.dumps(self.model.snapshot())}\n\n".encode())
            while True:
                try:
                    event = await asyncio.wait_for(q.get(), timeout=1.0)
                except asyncio.TimeoutError:
                    # a tick each second lets the page notice a station going stale (offline)
                    event = {"type": "tick", "online": {s: v.online for s, v in list(self.model.stations.items())},
                             "refused": dict(self.model.refused), "last_refusal": self.model.last_refusal}
                if event is None:
                    break
                await resp.write(f"data: {json.dumps(event)}\n\n".encode())
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        finally:
            self._clients.discard(q)
        return resp


def _command_body(raw: bytes, name: str) -> tuple[dict, str | None]:
    """A command's JSON body -> (its fields, None), or ({}, what is wrong with it)."""
    if not raw.strip():
        return {}, None
    try:
        body = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        return {}, "the command body is not UTF-8 text; send JSON such as {\"token\": \"...\"}"
    except (ValueError, RecursionError):
        return {}, "the command body is not JSON; send an object such as {\"token\": \"...\"}"
    if not isinstance(body, dict):
        return {}, "the command body must be a JSON object such as {\"token\": \"...\"}"
    extra = sorted(set(body) - set(BODY_FIELDS[name]))
    if extra:
        return {}, (f"cmd/{name} takes only {', '.join(BODY_FIELDS[name])} in its body, not "
                    f"{', '.join(repr(k[:40]) for k in extra[:5])}")
    for key, value in body.items():
        if not isinstance(value, str) or len(value) > MAX_TOKEN:
            return {}, f"{key!r} must be text of at most {MAX_TOKEN} characters"
    return body, None


async def _security_headers(request, response) -> None:
    for key, value in HEADERS.items():
        response.headers.setdefault(key, value)


def _offer(q: asyncio.Queue, event: dict) -> None:
    try:
        q.put_nowait(event)
    except asyncio.QueueFull:
        pass  # a stalled browser tab; it re-syncs from /api/state on reconnect


async def serve(model: HostModel, host: str, port: int, stop: asyncio.Event | None = None,
                ready=None, *, options: WebOptions = WebOptions(), warn=None) -> None:
    """Run the dashboard until `stop` is set (or forever); beyond loopback only as `options` allow (guard.exposure)."""
    tls, warning = exposure(host, port, options)
    if warning is not None:
        (warn or log.warning)(warning)
    dash = Dashboard(model, host=host, options=options)
    runner = web.AppRunner(dash.app, shutdown_timeout=2.0)
    await runner.setup()
    site = web.TCPSite(runner, host, port, ssl_context=tls)
    try:
        await site.start()
    except OSError as exc:
        await runner.cleanup()
        raise StripelineError(f"cannot serve the dashboard on {host}:{port} ({exc.strerror}); pick another --port") from None
    if ready is not None:
        shown = f"[{host}]" if ":" in host else host
        ready(f"{'https' if tls else 'http'}://{shown}:{port}/")
    try:
        await (stop.wait() if stop is not None else asyncio.Event().wait())
    finally:
        await runner.cleanup()


class WebServerThread:
    """The dashboard on its own event loop in a background thread (the demo; tests): `.url`, `.close()`."""

    def __init__(self, model: HostModel, host: str = "127.0.0.1", port: int = 8080, timeout: float = 10.0, *,
                 options: WebOptions = WebOptions()) -> None:
        import threading

        self.url: str | None = None
        self._error: BaseException | None = None
        self._ready = threading.Event()
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, args=(model, host, port, options), name="dashboard",
                                        daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("the dashboard did not start")
        if self._error is not None:
            raise self._error

    def _run(self, model, host, port, options) -> None:
        asyncio.set_event_loop(self._loop)
        self._stop = asyncio.Event()

        def ready(url):
            self.url = url
            self._ready.set()
        try:
            self._loop.run_until_complete(serve(model, host, port, self._stop, ready, options=options))
        except BaseException as exc:  # reported to the starting thread
            self._error = exc
            self._ready.set()
        finally:
            self._loop.close()

    def close(self, timeout: float = 10.0) -> None:
        if self._stop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout)

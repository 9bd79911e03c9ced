"""`stripeline host web`: an aiohttp server with the live dashboard page, fed over server-sent events."""

from __future__ import annotations

import asyncio
import json
import logging
from importlib import resources

from aiohttp import web

from stripeline.proto.errors import StripelineError

from .model import HostModel
from .picture import colorscale_png, heightmap_png

log = logging.getLogger(__name__)


class Dashboard:
    """The web app around a HostModel; each SSE client gets its own asyncio queue."""

    def __init__(self, model: HostModel) -> None:
        self.model = model
        self._clients: set[asyncio.Queue] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.app = web.Application()
        self.app.add_routes([
            web.get("/", self.index),
            web.get("/api/state", self.state),
            web.get("/api/colorscale.png", self.colorscale),
            web.get("/api/{station}/heightmap.png", self.heightmap),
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

    async def index(self, request) -> web.Response:
        html = resources.files("stripeline.host").joinpath("dashboard.html").read_text()
        return web.Response(text=html, content_type="text/html")

    async def state(self, request) -> web.Response:
        return web.json_response(self.model.snapshot())

    async def colorscale(self, request) -> web.Response:
        return web.Response(body=colorscale_png(), content_type="image/png")

    async def heightmap(self, request) -> web.Response:
        station = request.match_info["station"]
        v = self.model.stations.get(station)
        if v is None or v.heightmap is None:
            raise web.HTTPNotFound(text=f"no height map from station {station} yet")
        hm = v.heightmap
        png = await asyncio.to_thread(heightmap_png, hm.cells, hm.rows, hm.cols, hm.lo, hm.hi)
        return web.Response(body=png, content_type="image/png", headers={"Cache-Control": "no-store"})

    async def command(self, request) -> web.Response:
        station, name = request.match_info["station"], request.match_info["name"]
        try:
            body = await request.json()
        except json.JSONDecodeError:
            body = {}
        if not isinstance(body, dict):
            body = {}
        token = str(body.pop("token", "") or "")
        reply = await asyncio.to_thread(self.model.command, station, name, token, **body)
        return web.json_response(reply, status=200 if reply.get("ok") else 403)

    async def events(self, request) -> web.StreamResponse:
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
                    event = {"type": "tick", "online": {s: v.online for s, v in self.model.stations.items()},
                             "refused": dict(self.model.refused), "last_refusal": self.model.last_refusal}
                if event is None:
                    break
                await resp.write(f"data: {json.dumps(event)}\n\n".encode())
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        finally:
            self._clients.discard(q)
        return resp


def _offer(q: asyncio.Queue, event: dict) -> None:
    try:
        q.put_nowait(event)
    except asyncio.QueueFull:
        pass  # a stalled browser tab; it re-syncs from /api/state on reconnect


async def serve(model: HostModel, host: str, port: int, stop: asyncio.Event | None = None,
                ready=None) -> None:
    """Run the dashboard until `stop` is set (or forever)."""
    dash = Dashboard(model)
    runner = web.AppRunner(dash.app, shutdown_timeout=2.0)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    try:
        await site.start()
    except OSError as exc:
        await runner.cleanup()
        raise StripelineError(f"cannot serve the dashboard on {host}:{port} ({exc.strerror}); pick another --port") from None
    if ready is not None:
        ready(f"http://{host}:{port}/")
    try:
        await (stop.wait() if stop is not None else asyncio.Event().wait())
    finally:
        await runner.cleanup()


class WebServerThread:
    """The dashboard on its own event loop in a background thread (the demo; tests): `.url`, `.close()`."""

    def __init__(self, model: HostModel, host: str = "127.0.0.1", port: int = 8080, timeout: float = 10.0) -> None:
        import threading

        self.url: str | None = None
        self._error: BaseException | None = None
        self._ready = threading.Event()
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, args=(model, host, port), name="dashboard", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("the dashboard did not start")
        if self._error is not None:
            raise self._error

    def _run(self, model, host, port) -> None:
        asyncio.set_event_loop(self._loop)
        self._stop = asyncio.Event()

        def ready(url):
            self.url = url
            self._ready.set()
        try:
            self._loop.run_until_complete(serve(model, host, port, self._stop, ready))
        except BaseException as exc:  # reported to the starting thread
            self._error = exc
            self._ready.set()
        finally:
            self._loop.close()

    def close(self, timeout: float = 10.0) -> None:
        if self._stop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout)

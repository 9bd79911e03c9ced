"""CLI for the host side: `stripeline host web`, `stripeline host watch` and `stripeline router`."""

from __future__ import annotations

import asyncio

from stripeline.proto.session import add_zenoh_args, close_session, endpoints_from_args, open_session, wait_until_stopped

from .model import HostModel

DEMO_EDGE = "tcp/127.0.0.1:7447"


def register(subparsers) -> None:
    host = subparsers.add_parser("host", help="dashboards that watch stations over Zenoh")
    sub = host.add_subparsers(dest="host_command", metavar="VIEW", required=True)
    web = sub.add_parser("web", help="live web dashboard (default http://127.0.0.1:8080/)")
    web.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    web.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080)")
    web.add_argument("--stations", default="*", help="station id or key pattern to show (default all)")
    add_zenoh_args(web, connect=[DEMO_EDGE])
    web.set_defaults(func=run_web)
    watch = sub.add_parser("watch", help="live terminal view")
    watch.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    watch.add_argument("--stations", default="*", help="station id or key pattern to show (default all)")
    add_zenoh_args(watch, connect=[DEMO_EDGE])
    watch.set_defaults(func=run_watch)


def register_router(subparsers) -> None:
    router = subparsers.add_parser("router", help="a Zenoh router (Python, mode=router) relaying between stations and hosts")
    router.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    add_zenoh_args(router, listen=["tcp/127.0.0.1:7446"], mode="router")
    router.set_defaults(func=run_router)


def run_web(args) -> int:
    from .web import serve

    session = open_session(*endpoints_from_args(args))
    model = HostModel(session, args.stations).start()
    try:
        asyncio.run(serve(model, args.host, args.port, ready=lambda url: print(f"dashboard: {url}", flush=True)))
    except KeyboardInterrupt:
        pass
    finally:
        model.close()
        close_session(session)
    return 0


def run_watch(args) -> int:
    from .watch import watch

    session = open_session(*endpoints_from_args(args))
    model = HostModel(session, args.stations).start()
    try:
        return watch(model, args.duration)
    except KeyboardInterrupt:
        return 0
    finally:
        model.close()
        close_session(session)


def run_router(args) -> int:
    mode, connect, listen = endpoints_from_args(args)
    session = open_session(mode, connect, listen)
    try:
        print(f"router: listening on {listen}, connected to {connect}; Ctrl-C stops", flush=True)
        wait_until_stopped(args.duration)
    finally:
        close_session(session)
    return 0

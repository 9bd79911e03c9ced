"""Zenoh publishing: store-and-forward across a subscriber outage, history, commands with and without token, router."""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from station_util import TOKEN, edge_publisher, wait_for  # noqa: E402

from stripeline.proto.session import close_session, open_session  # noqa: E402
from stripeline.edge.store import PartStore  # noqa: E402
from stripeline.host.model import HostModel  # noqa: E402


def _collect(session, key):
    got = []
    sub = session.declare_subscriber(key, lambda s: got.append(json.loads(s.payload.to_string())))
    return sub, got


def _add(store, pub, n, cls="flat"):
    for _ in range(n):
        store.add({"class": cls, "decision": "pass", "max_height_mm": 3.0}, np.full((5, 7), 3.0, np.float32))
        pub.notify()


def test_subscriber_outage_loses_nothing_and_sends_nothing_twice(tmp_path):
    ep = "tcp/127.0.0.1:17411"
    store = PartStore(tmp_path / "p.sqlite", "outage")
    edge = open_session(listen=[ep])
    try:
        pub = edge_publisher(edge, "outage", store)
        host = open_session(connect=[ep])
        sub, got = _collect(host, "stripeline/outage/part")
        assert wait_for(lambda: pub.has_subscribers)
        _add(store, pub, 3)
        assert wait_for(lambda: len(got) == 3)
        sub.undeclare()
        close_session(host)                       # the subscriber goes away
        assert wait_for(lambda: not pub.has_subscribers)
        _add(store, pub, 4)
        assert wait_for(lambda: store.pending_count() == 4, timeout=3)   # waiting in the store, not lost
        host = open_session(connect=[ep])         # ... and comes back
        sub, got2 = _collect(host, "stripeline/outage/part")
        assert wait_for(lambda: len(got2) >= 4)
        assert wait_for(lambda: store.pending_count() == 0)
        _add(store, pub, 1)
        assert wait_for(lambda: len(got2) >= 5)
        seqs = [p["seq"] for p in got + got2]
        assert seqs == list(range(1, 9))          # every part once, in order
        assert len({p["id"] for p in got + got2}) == 8
        sub.undeclare()
        close_session(host)
        pub.close()
    finally:
        close_session(edge)
        store.close()


def test_queryables_and_commands_need_the_token(tmp_path):
    ep = "tcp/127.0.0.1:17412"
    store = PartStore(tmp_path / "p.sqlite", "cmds")
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    try:
        pub = edge_publisher(edge, "cmds", store)

        def get(sel, payload=None):
            replies = list(host.get(sel, payload=payload, timeout=3))
            assert len(replies) == 1, sel
            r = replies[0]
            return (True, json.loads(r.ok.payload.to_string())) if r.ok is not None else (False, json.loads(r.err.payload.to_string()))

        assert wait_for(lambda: list(host.get("stripeline/cmds/config", timeout=1)))
        ok, body = get("stripeline/cmds/part/last")
        assert not ok and "no part" in body["error"]
        _add(store, pub, 5)
        ok, body = get("stripeline/cmds/part/last")
        assert ok and body["seq"] == 5
        ok, body = get("stripeline/cmds/parts?since=2")
        assert ok and [p["seq"] for p in body] == [3, 4, 5]
        ok, body = get("stripeline/cmds/parts?since=x")
        assert not ok and "whole number" in body["error"]
        ok, body = get("stripeline/cmds/calibration")
        assert ok and body["image_size"] == [752, 480]

        ok, body = get("stripeline/cmds/cmd/stop")
        assert not ok and body["error"].startswith("refused: no token")
        ok, body = get("stripeline/cmds/cmd/start", json.dumps({"token": "nope-nope"}))
        assert not ok and body["error"].startswith("refused: wrong token")
        assert pub.calls == []                    # a refused command does nothing
        ok, body = get("stripeline/cmds/cmd/stop", json.dumps({"token": TOKEN}))
        assert ok and body == {"ok": True, "command": "stop", "done": "stop"}
        assert [c[0] for c in pub.calls] == ["stop"]
        pub.close()
    finally:
        close_session(host)
        close_session(edge)
        store.close()


def test_two_stations_through_a_python_router_reach_one_host_model(tmp_path):
    router_ep = "tcp/127.0.0.1:17420"
    router = open_session("router", listen=[router_ep])
    stores = [PartStore(tmp_path / f"{s}.sqlite", s) for s in ("line1", "line2")]
    # edges in client mode behind the router: they cannot reach the host directly
    edges = [open_session("client", connect=[router_ep]) for _ in stores]
    host = open_session("client", connect=[router_ep])
    model = None
    try:
        pubs = [edge_publisher(e, st.station, st) for e, st in zip(edges, stores)]
        _add(stores[0], pubs[0], 2)              # measured before the host exists: history catch-up
        model = HostModel(host).start()
        assert wait_for(lambda: all(s in model.stations and model.stations[s].online for s in ("line1", "line2")))
        assert wait_for(lambda: len(model.stations["line1"].parts) == 2)
        _add(stores[0], pubs[0], 1, "tall")
        _add(stores[1], pubs[1], 3, "steep")
        assert wait_for(lambda: len(model.stations["line1"].parts) == 3 and len(model.stations["line2"].parts) == 3)
        assert [p["seq"] for p in model.stations["line1"].parts] == [1, 2, 3]
        assert model.stations["line2"].counts == {"steep": 3}
        assert model.stations["line1"].heightmap.shape == (5, 7)
        assert model.command("line2", "start")["error"].startswith("refused")
        assert model.command("line2", "start", TOKEN)["ok"]
        pubs[0].close()
        close_session(edges[0])                  # a station going away shows offline
        assert wait_for(lambda: not model.stations["line1"].online, timeout=15)
        assert model.stations["line2"].online
        pubs[1].close()
    finally:
        if model is not None:
            model.close()
        for s in [host, *edges, router]:
            close_session(s)
        for st in stores:
            st.close()


def test_dashboard_back_after_outage_gets_backlog_and_history_once(tmp_path):
    """The dashboard's model is away while parts are measured: when it comes back it gets the waiting parts
    (store-and-forward) and the history (parts?since) both, and takes each seq exactly once."""
    ep = "tcp/127.0.0.1:17413"
    store = PartStore(tmp_path / "p.sqlite", "back")
    edge = open_session(listen=[ep])
    model = host = None
    try:
        pub = edge_publisher(edge, "back", store)
        host = open_session(connect=[ep])
        model = HostModel(host).start()
        assert wait_for(lambda: pub.has_subscribers)
        _add(store, pub, 3)
        assert wait_for(lambda: "back" in model.stations and len(model.stations["back"].parts) == 3)
        model.close()
        close_session(host)
        assert wait_for(lambda: not pub.has_subscribers)
        _add(store, pub, 4, "steep")
        host = open_session(connect=[ep])
        model = HostModel(host)
        events = []
        model.listeners.append(lambda e: events.append(e) if e["type"] == "part" else None)
        model.start()
        ok = wait_for(lambda: "back" in model.stations and len(model.stations["back"].parts) == 7, 15)
        assert ok, ([p["seq"] for p in model.stations["back"].parts], store.pending_count())
        assert wait_for(lambda: store.pending_count() == 0)
        v = model.stations["back"]
        assert sorted(p["seq"] for p in v.parts) == list(range(1, 8))
        assert sorted(e["part"]["seq"] for e in events) == list(range(1, 8))   # one event per part, no repeats
        assert v.counts == {"flat": 3, "steep": 4}
        pub.close()
    finally:
        if model is not None:
            model.close()
        if host is not None:
            close_session(host)
        close_session(edge)
        store.close()


def _get(session, sel, payload=None):
    replies = list(session.get(sel, payload=payload, timeout=3))
    assert len(replies) == 1, sel
    r = replies[0]
    return (True, json.loads(r.ok.payload.to_string())) if r.ok is not None else (False, json.loads(r.err.payload.to_string()))


def test_parts_query_limits_are_checked_not_bypassed(tmp_path):
    """parts?since=0;limit=-1 once returned the whole store past the 5,000 cap; every limit outside
    1..MAX_PARTS_REPLY, and any since or limit that is not a whole number, is refused with a clear error."""
    ep = "tcp/127.0.0.1:17414"
    store = PartStore(tmp_path / "p.sqlite", "lim")
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    try:
        pub = edge_publisher(edge, "lim", store)
        _add(store, pub, 6)
        assert wait_for(lambda: list(host.get("stripeline/lim/config", timeout=1)))
        for params in ("since=0;limit=-1", "since=0;limit=0", "since=0;limit=5001", "limit=1e3", "limit=abc",
                       "since=-1", "since=1.5", "limit=99999999999999999999999", "since=0;limit= 3"):
            ok, body = _get(host, f"stripeline/lim/parts?{params}")
            assert not ok and "limit a whole number 1..5000" in body["error"], params
        ok, body = _get(host, "stripeline/lim/parts?since=0;limit=2")
        assert ok and [p["seq"] for p in body] == [1, 2]
        ok, body = _get(host, "stripeline/lim/parts?since=4")
        assert ok and [p["seq"] for p in body] == [5, 6]
        pub.close()
    finally:
        close_session(host)
        close_session(edge)
        store.close()


def test_cmd_recipe_takes_names_only_and_never_tells_what_is_on_disk(tmp_path):
    """A path in cmd/recipe once told whether it existed; now a recipe is named from the station's recipe folder
    and every failure reads the same, whether the file is missing, elsewhere, or not a recipe."""
    from stripeline.edge.daemon.control import DaemonError
    from stripeline.edge.publish import PartPublisher, StationServer

    recipes = tmp_path / "recipes"
    recipes.mkdir()
    (recipes / "good.toml").write_text("ok")
    (recipes / "broken.toml").write_text("not a recipe")
    secret = tmp_path / "secret.toml"
    secret.write_text("x")
    loaded = []

    def recipe(request):   # as Controls.recipe + Pipeline.reload: the path's own error for a bad file
        path = Path(request["recipe"])
        if not path.exists():
            raise DaemonError(f"{path} does not exist")
        if path.read_text() != "ok":
            raise DaemonError(f"{path}: not a recipe (line 1)")
        loaded.append(path)
        return {"recipe": request["name"]}

    ep = "tcp/127.0.0.1:17415"
    store = PartStore(tmp_path / "p.sqlite", "rcp")
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    parts = PartPublisher(edge, "rcp", store).start()
    server = StationServer(edge, "rcp", parts, token=TOKEN, config=lambda: {}, calibration=lambda: None,
                           status=lambda: {}, commands={"recipe": recipe}, recipe_dir=recipes).start()
    try:
        assert wait_for(lambda: list(host.get("stripeline/rcp/config", timeout=1)))
        errors = set()
        for name in (str(secret), str(tmp_path / "missing.toml"), "../secret", "../secret.toml", "/etc/passwd",
                     "missing", "broken", "", 5, None, "a" * 300, "good/../../secret"):
            ok, body = _get(host, "stripeline/rcp/cmd/recipe", json.dumps({"token": TOKEN, "recipe": name}))
            assert not ok, name
            errors.add(body["error"].replace(repr(str(name)[:64]), "NAME"))
        assert len(errors) == 1, errors          # one text for every failure: nothing learned about the disk
        (error,) = errors
        assert "recipe folder" in error and str(tmp_path) not in error
        ok, body = _get(host, "stripeline/rcp/cmd/recipe", json.dumps({"token": TOKEN, "recipe": "good"}))
        assert ok and body["recipe"] == "good" and loaded == [recipes / "good.toml"]
        # non-UTF-8 or oversized payloads are a clean refusal, not an internal error
        for payload in (b"\xff\xfe{", b"{" * 100_000):
            ok, body = _get(host, "stripeline/rcp/cmd/recipe", payload)
            assert not ok and "must be JSON" in body["error"]
        ok, body = _get(host, "stripeline/rcp/cmd/recipe", json.dumps({"token": "wrong-wrong-wrong-wrong"}))
        assert not ok and body["auth_failed"] is True
    finally:
        server.close()
        parts.close()
        close_session(host)
        close_session(edge)
        store.close()


def test_dashboard_deduplicates_by_part_identity_not_seq(tmp_path):
    """A station whose store starts again at seq 1 (a new store file) and a restarted daemon (a new boot id on the
    same store) both have their new parts shown; the same part heard twice (live and history) is taken once."""
    ep = "tcp/127.0.0.1:17416"
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    model = None
    stores = []
    try:
        model = HostModel(host).start()
        store = PartStore(tmp_path / "a.sqlite", "ident")
        stores.append(store)
        pub = edge_publisher(edge, "ident", store)
        assert wait_for(lambda: pub.has_subscribers)
        _add(store, pub, 3)
        assert wait_for(lambda: "ident" in model.stations and len(model.stations["ident"].parts) == 3)
        pub.close()
        store.close()
        # the daemon restarts on the same store: seq goes on, a new boot id
        store = PartStore(tmp_path / "a.sqlite", "ident")
        stores.append(store)
        pub = edge_publisher(edge, "ident", store)
        assert wait_for(lambda: pub.has_subscribers)
        _add(store, pub, 2, "tall")
        assert wait_for(lambda: len(model.stations["ident"].parts) == 5), [p["seq"] for p in model.stations["ident"].parts]
        pub.close()
        # the store is replaced (a new disk): seq starts again at 1
        store = PartStore(tmp_path / "b.sqlite", "ident")
        stores.append(store)
        pub = edge_publisher(edge, "ident", store)
        assert wait_for(lambda: pub.has_subscribers)
        _add(store, pub, 3, "steep")
        v = model.stations["ident"]
        assert wait_for(lambda: len(v.parts) == 8), [p["seq"] for p in v.parts]
        assert [p["seq"] for p in v.parts] == [1, 2, 3, 4, 5, 1, 2, 3]
        assert v.counts == {"flat": 3, "tall": 2, "steep": 3}
        assert len({p["uid"] for p in v.parts}) == 8
        # history asked again: nothing taken twice
        assert model.fetch_since("ident", 0) == 0
        _add(store, pub, 1, "steep")             # and gap filling goes on in the new store's seq space
        assert wait_for(lambda: len(v.parts) == 9) and v.resume_from() == 4
        pub.close()
    finally:
        if model is not None:
            model.close()
        close_session(host)
        close_session(edge)
        for s in stores:
            s.close()


def test_the_station_rate_limits_commands_and_wrong_tokens(tmp_path):
    """3,000 unauthenticated commands in 8 s were all answered: now wrong tokens past a burst hold every caller off
    (a query does not say who sent it), and commands past their own burst are refused, each saying when to retry."""
    from stripeline.edge.publish import PartPublisher, StationServer

    ep = "tcp/127.0.0.1:17417"
    store = PartStore(tmp_path / "p.sqlite", "rate")
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    calls = []
    parts = PartPublisher(edge, "rate", store).start()
    server = StationServer(edge, "rate", parts, token=TOKEN, config=lambda: {}, calibration=lambda: None,
                           status=lambda: {}, commands={"stop": lambda r: calls.append(r) or {}},
                           command_rate=0.01, command_burst=8, failure_rate=0.01, failure_burst=3).start()
    try:
        assert wait_for(lambda: list(host.get("stripeline/rate/config", timeout=1)))
        stop = "stripeline/rate/cmd/stop"
        errors = [_get(host, stop, json.dumps({"token": f"guess-{i:016d}"}))[1]["error"] for i in range(5)]
        assert [e.split(":")[0] for e in errors] == ["refused"] * 3 + ["busy"] * 2
        assert "too many wrong tokens" in errors[-1] and "retry in" in errors[-1]
        ok, body = _get(host, stop, json.dumps({"token": TOKEN}))     # held off too, until the bucket refills
        assert not ok and body["error"].startswith("busy") and calls == []
    finally:
        server.close()
        parts.close()
    server = StationServer(edge, "rate", parts, token=TOKEN, config=lambda: {}, calibration=lambda: None,
                           status=lambda: {}, commands={"stop": lambda r: calls.append(r) or {}},
                           command_rate=0.01, command_burst=4).start()
    try:
        assert wait_for(lambda: list(host.get("stripeline/rate/cmd/stop", payload=json.dumps({"token": TOKEN}),
                                              timeout=1)))
        oks = [_get(host, stop, json.dumps({"token": TOKEN}))[0] for _ in range(5)]
        assert oks == [True] * 3 + [False] * 2 and len(calls) == 4
    finally:
        server.close()
        close_session(host)
        close_session(edge)
        store.close()


def test_notify_hands_the_part_over_before_it_returns(tmp_path):
    """While someone listens, notify() returns once the flusher has sent the part just stored (issue 16: the part
    does not wait for the interpreter's next switch); a flusher that cannot send (stopped) holds notify only for
    HANDOFF_S, and the part stays in the store."""
    import time

    ep = "tcp/127.0.0.1:17419"
    store = PartStore(tmp_path / "p.sqlite", "handoff")
    edge = open_session(listen=[ep])
    try:
        station = edge_publisher(edge, "handoff", store)
        pub = station.parts                         # the PartPublisher itself
        host = open_session(connect=[ep])
        sub, got = _collect(host, "stripeline/handoff/part")
        assert wait_for(lambda: pub.has_subscribers)
        for n in range(1, 6):
            # a busy caller: this thread holds the interpreter in pure Python but for the hand-off's wait
            store.add({"class": "flat", "decision": "pass", "max_height_mm": 3.0}, np.full((5, 7), 3.0, np.float32))
            pub.notify()
            assert store.pending_count() == 0, f"part {n} not sent when notify returned"
        assert pub.handoffs_timed_out == 0
        assert wait_for(lambda: len(got) == 5)
        # a flusher that no longer runs: notify gives up after HANDOFF_S and the part waits in the store
        pub._stop.set()
        pub._wake.set()
        pub._threads["flush"].join(timeout=3)
        pub._stop.clear()
        store.add({"class": "flat", "decision": "pass", "max_height_mm": 3.0}, np.full((5, 7), 3.0, np.float32))
        t0 = time.monotonic()
        pub.notify()
        assert time.monotonic() - t0 < 1.0          # bounded (HANDOFF_S), not a hang
        assert pub.handoffs_timed_out == 1 and store.pending_count() == 1
        sub.undeclare()
        close_session(host)
        station.close()
    finally:
        close_session(edge)
        store.close()

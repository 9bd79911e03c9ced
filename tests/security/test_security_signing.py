"""A host can refuse a forged part (issue 12, Zenoh): a station signs its parts, height maps and status with its key
(HMAC-SHA256, proto/signing.py); a host with that key drops and counts what the station did not sign, and says so.
Also: a part whose `station` disagrees with its key is refused whatever the keys."""

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1] / "station"))
from station_util import TOKEN, wait_for  # noqa: E402

from stripeline.edge.publish import PartPublisher, StationServer  # noqa: E402
from stripeline.edge.store import PartStore  # noqa: E402
from stripeline.host.model import HostModel  # noqa: E402
from stripeline.proto.session import close_session, open_session  # noqa: E402
from stripeline.proto.signing import SIG_FIELD, signed, verify  # noqa: E402

KEY = bytes.fromhex("8f1e2d3c4b5a69788796a5b4c3d2e1f000112233445566778899aabbccddeeff")
OTHER = bytes.fromhex("00" * 32)


def test_a_signature_covers_every_field_and_only_its_key_makes_it():
    part = {"station": "s1", "seq": 3, "t": 1765000000.123456, "class": "flat", "decision": "pass",
            "max_height_mm": 0.1 + 0.2, "centroid_mm": [1.5, -2.25], "uid": "ab" * 16}
    sent = json.loads(json.dumps(signed(part, KEY)))          # as it crosses the network
    assert verify(sent, KEY) is None
    assert sent[SIG_FIELD].startswith("hmac-sha256:")
    assert verify(sent, OTHER) == "forged"
    assert verify(part, KEY) == "unsigned"
    for field, value in (("decision", "fail"), ("seq", 4), ("max_height_mm", 0.3), ("station", "s2"),
                         ("centroid_mm", [1.5, -2.0]), ("extra", 1)):
        assert verify({**sent, field: value}, KEY) == "forged", field
    blob = np.arange(6, dtype="<f4").tobytes()
    meta = signed({"seq": 3, "id": "x", "shape": [2, 3], "dtype": "<f4"}, KEY, blob)
    assert verify(meta, KEY, blob) is None
    assert verify(meta, KEY, blob[:-4] + b"\0\0\0\0") == "forged"     # the cells are covered too
    assert signed(part, None) is part                          # no key: as it was


def _part(station, seq, **extra):
    return {"id": f"{station}-{seq}", "station": station, "seq": seq, "t": time.time(), "class": "flat",
            "decision": "pass", "max_height_mm": 3.0, **extra}


def test_a_host_with_the_key_refuses_forged_and_unsigned_parts_and_status(tmp_path):
    ep = "tcp/127.0.0.1:17481"
    store = PartStore(tmp_path / "p.sqlite", "sig1")
    edge = open_session(listen=[ep])
    forger_ep = "tcp/127.0.0.1:17483"
    forger = open_session(listen=[forger_ep])           # another peer on the plant network
    host = open_session(connect=[ep, forger_ep])
    plain_host = open_session(connect=[ep, forger_ep])
    parts = PartPublisher(edge, "sig1", store, key=KEY).start()
    server = StationServer(edge, "sig1", parts, token=TOKEN, config=lambda: {}, calibration=lambda: None,
                           status=lambda: {"belt_speed_mm_s": 50.0, "running": True}, commands={},
                           status_period=0.1).start()
    model = HostModel(host, keys={"sig1": KEY}).start()
    plain = HostModel(plain_host).start()            # no keys: takes what it hears (the threat)
    try:
        assert wait_for(lambda: parts.has_subscribers and "sig1" in model.stations and model.stations["sig1"].online)
        for _ in range(2):
            store.add({"class": "flat", "decision": "pass", "max_height_mm": 3.0}, np.full((4, 5), 3.0, np.float32))
            parts.notify()
        v = model.stations["sig1"]
        assert wait_for(lambda: len(v.parts) == 2 and v.heightmap is not None)
        assert v.signing and model.snapshot()["stations"][0]["signing"] is True
        assert v.last_status["belt_speed_mm_s"] == 50.0 and SIG_FIELD not in v.last_status
        # a peer on the same network publishes under the station's key: unsigned, with a made-up signature,
        # and a replay of a real signed part edited to fail
        real = json.loads(list(host.get("stripeline/sig1/part/last", timeout=3))[0].ok.payload.to_string())
        forged = [_part("sig1", 50, decision="fail"),
                  {**_part("sig1", 51), SIG_FIELD: "hmac-sha256:" + "0" * 64},
                  {**real, "decision": "fail", "uid": "cd" * 16},
                  signed(_part("sig1", 52), OTHER)]
        fake = forger.declare_publisher("stripeline/sig1/part")
        assert wait_for(lambda: fake.matching_status.matching)
        for p in forged:
            fake.put(json.dumps(p))
        cells = np.zeros((2, 2), "<f4").tobytes()
        forger.put("stripeline/sig1/heightmap", cells,
                   attachment=json.dumps({"seq": 60, "id": "x", "shape": [2, 2], "dtype": "<f4"}))
        forger.put("stripeline/sig1/status", json.dumps({"station": "sig1", "t": time.time(), "running": False,
                                                         "belt_speed_mm_s": 0.0}))
        assert wait_for(lambda: sum(model.refused.values()) >= 6, 5), dict(model.refused)
        assert model.refused["part unsigned"] == 1 and model.refused["part forged"] == 3
        assert model.refused["status unsigned"] == 1
        assert model.refused["heightmap unsigned"] == 1 and v.hm_meta["seq"] == 2
        assert "sig1" in model.last_refusal or "signed" in model.last_refusal
        time.sleep(0.3)
        assert [p["seq"] for p in v.parts] == [1, 2]           # none of them taken
        assert v.decisions == {"pass": 2}
        assert v.last_status.get("running") is True
        # the page is told: refused counts and the station's signing state are in the snapshot and tick
        snap = model.snapshot()
        assert snap["refused"]["part forged"] == 3 and snap["stations"][0]["signing"]
        # the host without the key took the forged ones: the difference the key makes
        assert wait_for(lambda: len(plain.stations["sig1"].parts) >= 5)
        assert not plain.stations["sig1"].signing
        # the station's history (parts?since) is signed too and taken once
        assert model.fetch_since("sig1", 0) == 0
    finally:
        model.close()
        plain.close()
        server.close()
        parts.close()
        for s in (host, plain_host, forger, edge):
            close_session(s)
        store.close()


def test_a_part_whose_station_disagrees_with_its_key_is_refused_and_counted(tmp_path):
    ep = "tcp/127.0.0.1:17482"
    forger = open_session(listen=[ep])
    host = open_session(connect=[ep])
    model = HostModel(host).start()
    try:
        fake = forger.declare_publisher("stripeline/lineA/part")
        assert wait_for(lambda: fake.matching_status.matching)
        fake.put(json.dumps(_part("lineA", 1)))
        assert wait_for(lambda: "lineA" in model.stations and len(model.stations["lineA"].parts) == 1)
        fake.put(json.dumps(_part("lineB", 2, decision="fail")))
        forger.put("stripeline/lineA/status", json.dumps({"station": "lineB", "t": time.time()}))
        assert wait_for(lambda: model.refused["part"] == 1 and model.refused["status"] == 1), dict(model.refused)
        assert "lineB" not in model.stations
        assert [p["station"] for p in model.stations["lineA"].parts] == ["lineA"]
        assert "field 'station'" in model.last_refusal
    finally:
        model.close()
        close_session(host)
        close_session(forger)

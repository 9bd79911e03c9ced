"""`stripeline host watch` and `stripeline devices`: what they print, from live data / this machine."""

import io
import re
import sys
import threading
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from station_util import edge_publisher, wait_for  # noqa: E402

from stripeline.proto.cli import main  # noqa: E402
from stripeline.edge import devices  # noqa: E402
from stripeline.proto.session import close_session, open_session  # noqa: E402
from stripeline.edge.store import PartStore  # noqa: E402
from stripeline.host.model import HostModel  # noqa: E402
from stripeline.host.watch import watch  # noqa: E402


def test_watch_prints_parts_and_station_health(tmp_path):
    ep = "tcp/127.0.0.1:17480"
    store = PartStore(tmp_path / "p.sqlite", "w1")
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    pub = edge_publisher(edge, "w1", store)
    model = HostModel(host).start()
    out = io.StringIO()
    try:
        assert wait_for(lambda: "w1" in model.stations and model.stations["w1"].online)
        t = threading.Thread(target=watch, args=(model, 2.5, out, 1.0))
        t.start()
        for h in (4.0, 9.0):
            store.add({"class": "flat", "decision": "pass" if h < 5 else "fail", "max_height_mm": h,
                       "volume_mm3": 100 * h, "probability": 1.0}, np.zeros((2, 2), np.float32))
            pub.notify()
        t.join(10)
        text = out.getvalue()
        assert "#1     flat" in text and "#2     flat" in text and "max   9.00 mm" in text
        assert "ONLINE" in text and "speed  120.0 mm/s" in text and "pass 1 fail 1" in text
        pub.close()
    finally:
        model.close()
        close_session(host)
        close_session(edge)
        store.close()


def test_malformed_samples_are_refused_counted_and_shown_and_the_feed_goes_on(tmp_path, monkeypatch):
    """Off the network: bad JSON, a bad field, a height map whose shape is not its payload's or is too big, a part
    claiming another station, one station too many. Each is refused by its schema and counted, none stops the feed."""
    import json
    import struct

    from stripeline.host import model as host_model

    monkeypatch.setattr(host_model, "MAX_STATIONS", 1)   # the good station takes the only place
    ep = "tcp/127.0.0.1:17481"
    store = PartStore(tmp_path / "p.sqlite", "w2")
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    model = HostModel(host).start()
    pubs = {k: edge.declare_publisher(f"stripeline/bad1/{k}") for k in ("part", "heightmap", "status")}
    extra = edge.declare_publisher("stripeline/extra1/status")
    out = io.StringIO()
    pub = None
    try:
        assert wait_for(lambda: all(p.matching_status.matching for p in [*pubs.values(), extra]))
        pub = edge_publisher(edge, "w2", store)
        assert wait_for(lambda: "w2" in model.stations and model.stations["w2"].online)
        t = threading.Thread(target=watch, args=(model, 2.5, out, 1.0))
        t.start()
        good = {"id": "bad1-1", "station": "bad1", "seq": 1, "t": 1.0, "class": "flat", "decision": "pass"}
        pubs["part"].put(b"{not json")
        pubs["part"].put(json.dumps(good | {"seq": "one"}))
        pubs["part"].put(json.dumps(good | {"station": "w2"}))
        meta = {"seq": 1, "id": "bad1-1", "shape": [1000, 1000], "dtype": "<f4"}
        pubs["heightmap"].put(struct.pack("<4f", 1, 2, 3, 4), attachment=json.dumps(meta))
        pubs["heightmap"].put(b"\0" * 16, attachment=json.dumps(meta | {"shape": [2048, 1024]}))
        pubs["heightmap"].put(b"\0" * 16)
        pubs["status"].put('{"station": "bad1", "t": NaN}')
        extra.put(json.dumps({"station": "extra1", "t": 1.0}))
        store.add({"class": "flat", "decision": "pass", "max_height_mm": 4.0}, np.zeros((2, 2), np.float32))
        pub.notify()
        assert wait_for(lambda: sum(model.refused.values()) == 8 and len(model.stations["w2"].parts) == 1)
        assert model.refused == {"part": 3, "heightmap": 3, "status": 2}
        assert set(model.stations) == {"w2"}      # nothing malformed made a station appear
        assert model.snapshot()["refused"] == {"part": 3, "heightmap": 3, "status": 2}
        t.join(10)
        text = out.getvalue()
        assert "#1     flat" in text
        assert re.search(r"refused [1-8] malformed messages; last: stripeline/(bad1|extra1)/(part|heightmap|status): ", text), text
        pub.close()
    finally:
        for p in [*pubs.values(), extra]:
            p.undeclare()
        model.close()
        close_session(host)
        close_session(edge)
        store.close()


def test_class_counts_stay_bounded():
    from stripeline.host import model as host_model

    model = HostModel(session=None)                      # _take needs no network
    v = model.view("c1")
    for seq in range(1, 101):
        model._take(v, {"id": f"c1-{seq}", "station": "c1", "seq": seq, "t": 1.0, "class": f"k{seq}", "decision": "pass"})
    assert len(v.counts) == host_model.MAX_CLASSES + 1 and v.counts[host_model.OTHER_CLASS] == 100 - host_model.MAX_CLASSES
    assert sum(v.counts.values()) == 100 and v.decisions == {"pass": 100}


def test_devices_lists_cameras_from_sysfs_and_speaks_plainly(tmp_path, capsys):
    node = tmp_path / "video0"
    node.mkdir()
    (node / "name").write_text("USB Camera\n")
    (node / "index").write_text("0\n")
    meta = tmp_path / "video1"
    meta.mkdir()
    (meta / "name").write_text("USB Camera\n")
    (meta / "index").write_text("1\n")
    cams = devices.cameras(tmp_path)
    assert cams == [{"device": "/dev/video0", "name": "USB Camera", "capture_node": True},
                    {"device": "/dev/video1", "name": "USB Camera", "capture_node": False}]
    assert main(["devices"]) == 0
    text = capsys.readouterr().out
    assert "cameras:" in text and "serial ports:" in text and "USB serial adapters:" in text
    adapters, problem = devices.usb_adapters()
    # on this machine either libusb works (adapters listed) or the output says plainly what is missing
    assert problem is None or problem in text
    assert devices.SERIAL_BRIDGES[(0x1A86, 0x7523)] == "WCH CH340"


def test_a_missing_camera_says_what_to_check():
    import pytest

    from stripeline.edge.camera import CameraError
    from stripeline.edge.camera.device import DeviceSource

    with pytest.raises(CameraError, match="cannot be opened: check it is plugged in"):
        DeviceSource("/dev/video97")


def test_router_command_runs_and_stops():
    assert main(["router", "--duration", "0.5", "-l", "tcp/127.0.0.1:17485"]) == 0


def test_renderer_camera_outside_the_demo_is_refused_plainly(tmp_path):
    import pytest

    from stripeline.edge.camera import CameraError, open_source

    with pytest.raises(CameraError, match="runs inside `stripeline demo`"):
        open_source({"source": "renderer"})

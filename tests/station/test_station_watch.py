"""`stripeline host watch` and `stripeline devices`: what they print, from live data / this machine."""

import io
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

"""The dashboard's pieces without a browser: the live frame's payload (edge builds, proto checks), the host's alarm
book and its silent-station rule, the recipe limits from `config`, the 3-D surface, and the CSV download against
the store export."""

import csv
import io
import json
import math
import time
from array import array
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from stripeline.edge.daemon.sensor_view import SensorView, frame_message
from stripeline.host.alarms import MAX_ACTIVE, SILENT_ID, AlarmBook
from stripeline.host.export import parts_csv
from stripeline.host.model import parse_limits
from stripeline.host.picture import surface
from stripeline.proto.frame import check_frame_png, parse_frame_attachment
from stripeline.proto.payloads import PayloadError


def stripe_image(rows=480, cols=640, row=200.0, tilt=30.0):
    """A stripe drawn here (the oracle), not by the edge: a Gaussian line at row + tilt * col / cols."""
    y = np.arange(rows, dtype=np.float32)[:, None]
    centre = row + tilt * np.arange(cols, dtype=np.float32) / cols
    return (8 + 230 * np.exp(-0.5 * ((y - centre[None]) / 1.4) ** 2)).astype(np.uint8), centre


def test_frame_message_downscales_and_places_the_stripe_where_it_is():
    image, centre = stripe_image()
    from stripeline.edge.daemon.sensor_view import stripe_rows
    png, meta = frame_message(image, 77, 1.7e9, stripe=stripe_rows(image),
                              profile_x=np.linspace(-50, 50, 640), profile_z=np.full(640, 2.5))
    meta = parse_frame_attachment(json.dumps(meta))
    assert check_frame_png(meta, png) == png
    small = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert small.shape == (240, 320) and meta["shape"] == [240, 320] and meta["source_shape"] == [480, 640]
    xs, ys = np.array(meta["stripe_x"]), np.array(meta["stripe_y"])
    assert len(xs) >= 300
    # in the small picture the stripe is at (row + 0.5) / 2 - 0.5 of the big one's column 2x
    want = (centre[np.round((xs + 0.5) * 2 - 0.5).astype(int)] + 0.5) * 0.5 - 0.5
    assert np.max(np.abs(ys - want)) < 0.3
    # and the picture itself is brightest there
    for x, y in zip(xs[::40].astype(int), ys[::40]):
        assert abs(int(np.argmax(small[:, x])) - y) <= 1.0
    assert len(meta["profile_x_mm"]) == 320 and set(meta["profile_z_mm"]) == {2.5}


def test_a_16_bit_frame_is_shown_in_8_bits_and_unseen_profile_points_are_left_out():
    image, _ = stripe_image()
    png, meta = frame_message(image.astype(np.uint16) * 200, 1, 1.0, profile_x=np.array([0.0, 1.0, np.nan]),
                              profile_z=np.array([1.0, np.nan, 2.0]))
    small = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert small.dtype == np.uint8 and small.max() > 200
    assert meta["profile_x_mm"] == [0.0] and meta["profile_z_mm"] == [1.0]


@pytest.mark.parametrize("change, field", [
    ({"stripe_y": [1.0]}, "stripe_y"),                # lengths differ from stripe_x
    ({"shape": [0, 10]}, "shape[0]"),
    ({"encoder": 1.5}, "encoder"),
    ({"format": "jpeg"}, "format"),
    ({"profile_z_mm": [float("nan")]}, "profile_z_mm[0]"),
])
def test_a_bad_frame_attachment_is_refused_naming_the_field(change, field):
    meta = {"t": 1.0, "encoder": 3, "shape": [2, 2], "format": "png", "stripe_x": [0.0, 1.0], "stripe_y": [0.5, 0.5],
            "profile_x_mm": [0.0], "profile_z_mm": [1.0]}
    with pytest.raises(PayloadError) as exc:
        parse_frame_attachment(json.dumps({**meta, **change}))
    assert exc.value.field == field


def test_a_frame_payload_that_is_no_png_of_its_shape_is_refused():
    _, png = cv2.imencode(".png", np.zeros((4, 6), np.uint8))
    png = png.tobytes()
    meta = {"shape": [4, 6]}
    assert check_frame_png(meta, png) == png
    with pytest.raises(PayloadError, match="not a PNG"):
        check_frame_png(meta, b"GIF89a" + png)
    with pytest.raises(PayloadError, match="6 x 4 PNG but field 'shape' says 4 x 6"):
        check_frame_png({"shape": [6, 4]}, png)
    with pytest.raises(PayloadError, match="over the"):
        check_frame_png(meta, png + bytes(600 * 1024))


def wait(predicate, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def test_the_sensor_view_sends_at_most_one_frame_a_period_from_its_own_thread():
    sent = []
    now = [0.0]
    view = SensorView(lambda png, att: sent.append((png, json.loads(att))), period=0.5, clock=lambda: now[0],
                      stripe=lambda img: np.full(img.shape[1], 3.0)).start()
    try:
        image = np.zeros((20, 40), np.uint8)
        profile = SimpleNamespace(x=np.arange(40.0), z=np.zeros(40))
        assert view.offer(image, 1, profile)
        assert wait(lambda: len(sent) == 1)
        assert not view.offer(image, 2, profile)       # the same instant: not taken
        now[0] = 0.2
        assert not view.offer(image, 3, profile)       # 0.2 s later: not taken either
        now[0] = 0.6
        assert view.offer(image, 4, profile)
        assert wait(lambda: len(sent) == 2)
        assert [m["encoder"] for _, m in sent] == [1, 4] and view.replaced == 0 and view.errors == 0
        assert all(m["stripe_y"] == [3.0] * 40 for _, m in sent)
    finally:
        view.close()


def test_alarm_book_keeps_raised_and_cleared_and_bounds_both():
    book = AlarmBook("s1", silent_s=5.0)
    a = {"id": "belt_speed", "state": "raised", "severity": "fault", "text": "slow", "raised": 10.0, "cleared": None}
    assert book.take(a)["state"] == "raised"
    assert [x["id"] for x in book.summary()["active"]] == ["belt_speed"]
    book.take({**a, "state": "cleared", "cleared": 20.0})
    s = book.summary()
    assert s["active"] == [] and s["cleared"][0]["cleared"] == 20.0
    book.take(a)
    book.take({**a, "state": "cleared", "cleared": 30.0})
    assert len(book.summary()["cleared"]) == 1               # one entry per rule: a flapping one does not flood
    for i in range(MAX_ACTIVE + 3):
        book.take({**a, "id": f"r{i}"})
    assert len(book.active) == MAX_ACTIVE and book.overflow == 3


def test_the_silent_rule_raises_after_its_delay_and_clears_when_status_comes_back():
    book = AlarmBook("s1", silent_s=5.0)
    assert book.silent(100.0, 0.0) is None                   # never heard: nothing to miss
    assert book.silent(104.0, 100.0) is None
    raised = book.silent(105.5, 100.0)
    assert raised["id"] == SILENT_ID and raised["state"] == "raised" and raised["raised"] == 105.0
    assert "no status for more than 5 s" in raised["text"]
    assert book.silent(106.0, 100.0) is None                 # raised once
    cleared = book.silent(107.0, 107.0)
    assert cleared["state"] == "cleared" and cleared["cleared"] == 107.0 and SILENT_ID not in book.active


def test_recipe_limits_from_config_are_checked():
    assert parse_limits(b'{"station": "a"}') is None
    assert parse_limits(json.dumps({"limits": {"max_height_mm": [3, 60], "footprint_mm2": [100, None]}}).encode()) == \
        {"max_height_mm": [3.0, 60.0], "footprint_mm2": [100.0, None]}
    for bad in ({"limits": {"h": [1]}}, {"limits": {"h": ["1", 2]}}, {"limits": {"h": [True, 2]}}, {"limits": [1, 2]}):
        with pytest.raises(PayloadError, match="limits"):
            parse_limits(json.dumps(bad).encode())
    with pytest.raises(PayloadError, match="not JSON"):
        parse_limits(b"\xff")
    with pytest.raises(PayloadError):
        parse_limits(b'{"limits": {"h": [NaN, 1]}}')


def test_surface_is_bounded_and_keeps_unseen_cells_unseen():
    rows, cols = 300, 200
    cells = array("f", [float(r) for r in range(rows) for _ in range(cols)])
    cells[5] = math.nan
    s = surface(cells, rows, cols, [0.2, 0.25], max_side=96)
    assert s["rows"] <= 96 and s["cols"] <= 96 and len(s["z"]) == s["rows"] * s["cols"]
    step = math.ceil(300 / 96)
    assert s["pitch_mm"] == [0.2 * step, 0.25 * step]
    assert s["z"][s["cols"]] == float(step)                  # row 1 of the surface is row `step` of the map
    small = array("f", [1.0, math.nan, 2.0, 3.0])
    assert surface(small, 2, 2)["z"] == [1.0, None, 2.0, 3.0]


def test_the_pages_csv_is_the_store_exports_csv():
    """host/export.py repeats edge/store_cli.py's rules (the host cannot import the edge): the same parts give
    the same file."""
    from stripeline.edge.store_cli import csv_columns, csv_row

    parts = [{"seq": 1, "uid": "a" * 32, "boot_id": "b" * 16, "id": "s-1", "station": "s", "t": 1.7e9, "class": "flat",
              "decision": "pass", "max_height_mm": 4.25, "centroid_mm": [1.5, 2.0], "failed_limits": []},
             {"seq": 2, "uid": "c" * 32, "boot_id": "b" * 16, "id": "s-2", "station": "s", "t": 1.7e9 + 1.5,
              "class": "=cmd()", "decision": "fail", "max_height_mm": 2.0, "recipe": "r", "heads": {"laser": {}},
              "failed_limits": [{"limit": "max_height_mm", "value": 2.0, "min": 3.0, "max": 60.0}]}]
    rows = [{**p, "delivered": 1} for p in parts]
    cols = csv_columns(rows)
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow(cols)
    for r in rows:
        w.writerow(csv_row(r, cols))
    assert parts_csv(parts) == out.getvalue()
    table = list(csv.reader(io.StringIO(parts_csv(parts))))
    assert table[2][table[0].index("class")] == "'=cmd()"    # a formula is never run by a spreadsheet


def test_a_status_in_flight_does_not_raise_again_what_was_cleared():
    book = AlarmBook("s1")
    a = {"id": "belt_speed", "state": "raised", "severity": "warning", "text": "slow", "raised": 10.0, "cleared": None,
         "t": 10.0}
    book.take(a)
    book.take({**a, "state": "cleared", "cleared": 20.0, "t": 20.0})
    assert book.stale("belt_speed", 19.5)        # a status sent before the clear still lists it: ignored
    assert not book.stale("belt_speed", 20.5)    # one sent after the clear that lists it: raised again
    assert not book.stale("latency", 1.0)


def test_the_views_routes_refuse_bad_frames_and_requests(tmp_path):
    """Over Zenoh and HTTP: a frame that fails its schema or its signature is refused and counted, a good one is
    served as it came; a head that is not one, a station not heard, a flood of CSV downloads are refused."""
    import urllib.error
    import urllib.request

    from stripeline.edge.daemon.sensor_view import frame_message
    from stripeline.host.model import HostModel
    from stripeline.host.web import WebServerThread
    from stripeline.proto.session import close_session, open_session
    from stripeline.proto.signing import signed

    key = bytes.fromhex("22" * 32)
    ep = "tcp/127.0.0.1:17438"
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    model = HostModel(host, keys={"signed1": key}).start()
    web = WebServerThread(model, "127.0.0.1", 18439)

    def get(path):
        try:
            with urllib.request.urlopen(web.url + path, timeout=15) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read()
    try:
        png, meta = frame_message(np.zeros((40, 60), np.uint8), 5, time.time())
        plain, signed_pub = edge.declare_publisher("stripeline/open1/frame"), edge.declare_publisher("stripeline/signed1/frame")
        assert wait(lambda: plain.matching_status.matching and signed_pub.matching_status.matching)
        plain.put(b"not a png", attachment=json.dumps(meta))
        plain.put(png, attachment=json.dumps({**meta, "shape": [41, 60]}))
        signed_pub.put(png, attachment=json.dumps(meta))                          # unsigned, for a signed station
        signed_pub.put(png, attachment=json.dumps(signed(meta, key, png + b"x")))  # signed over other bytes
        assert wait(lambda: model.refused["frame"] == 2 and model.refused["frame unsigned"] == 1
                    and model.refused["frame forged"] == 1), dict(model.refused)
        assert get("api/open1/frame.png")[0] == 404
        plain.put(png, attachment=json.dumps(meta))
        signed_pub.put(png, attachment=json.dumps(signed(meta, key, png)))
        assert wait(lambda: get("api/open1/frame.png") == (200, png) and get("api/signed1/frame.png") == (200, png))
        assert get("api/open1/heightmap.png?head=infrared")[0] == 400
        assert get("api/open1/surface.json?head=colour")[0] == 404
        assert get("api/nobody/parts.csv")[0] == 404                 # not heard, and no store answers
        assert get("api/a*b/parts.csv")[0] == 400
        codes = [get("api/nobody/parts.csv")[0] for _ in range(3)]
        assert codes[-1] == 429, codes                                # a few downloads a minute per client
    finally:
        web.close()
        model.close()
        close_session(host)
        close_session(edge)


@pytest.mark.parametrize("value, why", [("0", "out of range"), ("nan", "not a finite number"), ("x", "not a number")])
def test_host_web_refuses_a_silent_delay_that_is_no_positive_time(value, why):
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).parent / "stripeline"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "stripeline"]
    r = subprocess.run([*cmd, "host", "web", "--silent-after", value], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--silent-after" in r.stderr and why in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_the_colour_scale_is_the_recipes_when_the_station_sends_its_limits():
    from stripeline.host.picture import SCALE_MM, recipe_scale

    assert recipe_scale(None) == SCALE_MM
    assert recipe_scale({"footprint_mm2": [100.0, None]}) == SCALE_MM
    assert recipe_scale({"max_height_mm": [3.0, None]}) == SCALE_MM          # no top: the default's
    assert recipe_scale({"max_height_mm": [3.0, 25.0]}) == (0.0, 25.0)
    assert recipe_scale({"max_height_mm": [None, -5.0]}) == SCALE_MM         # not above the belt


def test_the_host_counts_parts_not_measured_and_for_review_once_each():
    from stripeline.host.model import HostModel
    model = HostModel(None)       # no session needed: parts are handed in as the subscriber would
    v = model.view("st1")
    base = {"station": "st1", "t": 100.0, "id": "p"}
    parts = [{**base, "seq": 1, "class": "flat", "decision": "pass"},
             {**base, "seq": 2, "class": "unmeasured", "decision": "fail", "not_measured": "no laser profile in the gate"},
             {**base, "seq": 3, "class": "flat", "decision": "pass", "review": "gate and laser disagree on length"},
             {**base, "seq": 4, "class": "unmeasured", "decision": "fail", "not_measured": ""}]
    for p in parts + parts[1:3]:   # the last two again (a history fetch overlapping live parts): counted once
        model._take(v, p)
    summary = model.snapshot()["stations"][0]
    assert summary["flags"] == {"not_measured": 2, "review": 1}
    assert summary["decisions"] == {"pass": 2, "fail": 2}
    assert [p.get("not_measured") for p in summary["parts"]] == [None, "no laser profile in the gate", None, ""]

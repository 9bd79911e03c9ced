"""The dashboard's views in real headless Chromium, fed by a station's Zenoh side with crafted but schema-true
messages: the live frame with its stripe where it was drawn, the profile plot, the 3-D view turning under the mouse,
run charts with the recipe's limits, alarms raised and cleared (the station's and the host's own "gone silent"),
both heads side by side with their agreement and the colour head's hit rate, the CSV download, and parts not measured
or flagged for review (list, card, header count)."""

import csv
import io
import json
import sys
import time
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import TOKEN, close_all, wait_for  # noqa: E402
from browser_util import browser, needs_chromium  # noqa: E402

from stripeline.edge.publish import PartPublisher, StationServer  # noqa: E402
from stripeline.edge.store import PartStore  # noqa: E402
from stripeline.host.model import HostModel  # noqa: E402
from stripeline.host.web import WebServerThread  # noqa: E402
from stripeline.proto.session import open_session  # noqa: E402

pytestmark = [pytest.mark.browser,
              needs_chromium]

LIMITS = {"max_height_mm": [3.0, 40.0], "footprint_mm2": [100.0, None]}     # a recipe topping out at 40 mm
STRIPE_ROW = 300.0      # where the test's own frame has its laser line (camera pixels, 640 x 480)


def stripe_frame(rows=480, cols=640, row=STRIPE_ROW, tilt=40.0):
    """A camera frame drawn here (not by the edge): a Gaussian stripe at `row` + tilt * (col/cols) on a dark belt."""
    y = np.arange(rows, dtype=np.float32)[:, None]
    centre = row + tilt * np.arange(cols, dtype=np.float32)[None, :] / cols
    return (10 + 220 * np.exp(-0.5 * ((y - centre) / 1.5) ** 2)).astype(np.uint8), centre[0]


def record(h, cls="flat", *, recipe_fail=False, colour=None, disagree=False, missing=None):
    m = {"max_height_mm": h, "mean_height_mm": h * 0.9, "top_range_mm": 0.5, "slope_deg": 1.0,
         "volume_mm3": 40.0 * h, "footprint_mm2": 400.0}
    rec = {"class": cls, "decision": "fail" if recipe_fail else "pass", **m,
           "failed_limits": [{"limit": "max_height_mm", "value": h, "min": 3.0, "max": 40.0}] if recipe_fail else []}
    if colour is not None:
        c = {**m, "max_height_mm": colour, "class": cls, "decision": rec["decision"], "points": 5000,
             "capture_count": 100, "process_ms": 40.0}
        rec.update(heads={"laser": {**m, "class": cls, "decision": rec["decision"]}, "colour": c},
                   class_head="laser", agreement={"max_height_mm": round(colour - h, 3)}, disagree=disagree)
    if missing:
        rec.update(heads={"laser": {**m, "class": cls, "decision": rec["decision"]}}, missing_head="colour",
                   missing_reason="colour head: 12 points reconstructed (< 200): lens covered?")
    return rec


def dome(h, rows=30, cols=40):
    y, x = np.mgrid[0:rows, 0:cols]
    z = np.clip(h * (1 - ((x - cols / 2) / (cols / 2.5)) ** 2 - ((y - rows / 2) / (rows / 2.5)) ** 2), 0, None)
    return z.astype(np.float32)


def test_views_alarms_heads_and_csv_in_headless_chromium(tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    ep = "tcp/127.0.0.1:17436"
    st = "dash1"
    store = PartStore(tmp_path / "p.sqlite", st)
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    parts = PartPublisher(edge, st, store).start()
    server = StationServer(edge, st, parts, token=TOKEN, config=lambda: {"station": st, "limits": LIMITS},
                           calibration=lambda: None, commands={},
                           status=lambda: {"belt_speed_mm_s": 40.0, "counters": {"colour_hit_rate": 0.75,
                                                                                 "colour_parts": 3, "colour_missing": 1}},
                           status_period=0.2).start()
    alarm_pub = edge.declare_publisher(f"stripeline/{st}/alarm")
    colour_pub = edge.declare_publisher(f"stripeline/{st}/colour/heightmap")
    model = HostModel(host, silent_s=1.5).start()
    web = WebServerThread(model, "127.0.0.1", 18437)
    card = f'section.station[data-station="{st}"]'
    js = lambda script: driver.execute_script(script)      # noqa: E731
    try:
        with browser(webgl=True) as driver:
            driver.set_window_size(1500, 1800)
            driver.get(web.url)
            assert wait_for(lambda: parts.has_subscribers, 10)
            heights = [8.0, 2.0, 12.0, 9.0]          # the second is below the recipe's 3 mm: it fails
            for i, h in enumerate(heights):
                rec = record(h, missing=True) if i == 3 else \
                    record(h, recipe_fail=h < 3.0, colour=h + (1.5 if i == 2 else 0.1), disagree=i == 2)
                store.add(rec, dome(h), {"pitch_mm": [0.5, 0.5]})
                parts.notify()
                time.sleep(0.15)
            # the colour head's map of the third part: the laser's grid, 1.5 mm higher at its top
            meta = {"seq": 3, "id": "dash1-colour", "shape": [30, 40], "dtype": "<f4", "pitch_mm": [0.5, 0.5]}
            colour_pub.put(dome(13.5).tobytes(), attachment=json.dumps(meta))
            image, centre = stripe_frame()
            prof = SimpleNamespace(x=np.linspace(-60, 60, 640), z=np.where(np.arange(640) % 50 < 25, 4.0, 0.0))
            assert wait_for(lambda: parts.offer_frame(image, 1234, prof), 10), "nobody listened on frame"

            rows = f"{card} table.parts tbody tr"
            assert wait_for(lambda: len(driver.find_elements(By.CSS_SELECTOR, rows)) == 4, 15)
            why = [r.find_element(By.CSS_SELECTOR, "td.why").text for r in driver.find_elements(By.CSS_SELECTOR, rows)]
            assert "max_height_mm 2.00 < min 3.00" in why

            # the live frame: drawn with the stripe in red where the test drew its line (downscaled 640 -> 320)
            frame = f"{card} canvas.frame"
            assert wait_for(lambda: int(js(f"return document.querySelector('{frame}').dataset.stripe || 0")) > 250, 15)
            red = js(f"""const c = document.querySelector('{frame}'), g = c.getContext('2d');
                const out = []; for (const x of [20, 160, 300]) {{ const col = g.getImageData(x, 0, 1, c.height).data;
                let best = -1; for (let y = 0; y < c.height; y++) if (col[4*y] > 200 && col[4*y+1] < 80) {{ best = y; break; }}
                out.push(best); }} return [c.width, c.height, out];""")
            assert red[:2] == [320, 240]
            for x, y in zip((20, 160, 300), red[2]):
                want = (centre[2 * x] + 0.5) * 0.5 - 0.5
                assert abs(y - want) <= 1.5, (x, y, want)
            # the live profile: a plot with every seen point, in mm
            assert wait_for(lambda: js(f"return document.querySelector('{card} .profile-chart').dataset.points") == "320", 10)
            assert driver.find_elements(By.CSS_SELECTOR, f"{card} .profile-chart canvas")
            assert "height (mm)" in driver.find_element(By.CSS_SELECTOR, f"{card} .profile-chart").text

            # the 3-D view: a WebGL canvas with the last part's mesh, turned by dragging
            v3 = f"{card} canvas.view3d"
            assert wait_for(lambda: int(js(f"return document.querySelector('{v3}').dataset.triangles || 0")) > 100, 20)
            assert js(f"return document.querySelector('{v3}').dataset.gl") in ("webgl", "webgl2")
            assert js(f"return document.querySelector('{v3}').dataset.seq") == "4"
            before = float(js(f"return document.querySelector('{v3}').dataset.azimuth"))
            el = driver.find_element(By.CSS_SELECTOR, v3)
            ActionChains(driver).move_to_element(el).click_and_hold().move_by_offset(120, 10).release().perform()
            after = float(js(f"return document.querySelector('{v3}').dataset.azimuth"))
            assert abs(after - before) > 0.2, (before, after)
            # something was drawn: the canvas is not all one colour
            assert js(f"""const c = document.querySelector('{v3}'), g = document.createElement('canvas');
                g.width = c.width; g.height = c.height; const x = g.getContext('2d'); x.drawImage(c, 0, 0);
                const d = x.getImageData(0, 0, g.width, g.height).data; const s = new Set();
                for (let i = 0; i < d.length; i += 397 * 4) s.add(d[i] + ',' + d[i+1] + ',' + d[i+2]); return s.size;""") > 5

            # trends: a run chart per measurement with the recipe's limits (from the station's config reply)
            trend = f"{card} .trend[data-m=max_height_mm]"
            assert wait_for(lambda: js(f"return document.querySelector('{trend}').dataset.limits") == "3,40", 10)
            # the height colour scale is the station's recipe's (belt to its max_height_mm limit), legend and 3-D alike
            assert wait_for(lambda: driver.find_element(By.CSS_SELECTOR, f"{card} .scale .hi").text == "40 mm", 10)
            with urllib.request.urlopen(f"{web.url}api/{st}/surface.json", timeout=15) as r:
                assert json.loads(r.read())["scale_mm"] == [0.0, 40.0]
            assert js(f"return document.querySelector('{trend}').dataset.points") == "4"
            assert js(f"return document.querySelector('{card} .trend[data-m=footprint_mm2]').dataset.limits") == "100,"
            assert driver.find_element(By.CSS_SELECTOR, f"{card} table.shares").text.startswith("flat 4 100.0 %")

            # both heads: the colour head's map beside the laser's, the agreement, the hit rate
            assert wait_for(lambda: js(f"const i = document.querySelector('{card} img.map-colour'); "
                                       "return i.complete && i.naturalWidth > 0"), 10)
            badge = driver.find_element(By.CSS_SELECTOR, f"{card} .agree-badge")
            assert "colour head missing" in badge.text and "lens covered" in badge.text
            cells = [r.find_elements(By.TAG_NAME, "td")[-1].text for r in driver.find_elements(By.CSS_SELECTOR, rows)]
            assert cells == ["colour missing", "both · DISAGREE", "both · agree", "both · agree"]
            assert "colour head hit rate 75.0 %" in driver.find_element(By.CSS_SELECTOR, f"{card} .hit-rate").text
            assert "2 of the last 3" not in driver.find_element(By.CSS_SELECTOR, f"{card} .hit-rate").text

            # alarms: raised and cleared by the station, each a sentence with its times
            t0 = time.time()
            text = "belt speed 14.8 mm/s is 67% below its set-point 44.0 mm/s: check the belt for a load or slip"
            raised = {"station": st, "t": t0, "seq": 1, "id": "belt_speed", "state": "raised", "severity": "fault",
                      "text": text, "raised": t0, "cleared": None}
            alarm_pub.put(json.dumps(raised))
            line = f"{card} .alarms p.alarm[data-id=belt_speed]"
            assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, f"{line}[data-state=raised]"), 10)
            assert driver.find_element(By.CSS_SELECTOR, line).text.startswith("Fault since ")
            assert text in driver.find_element(By.CSS_SELECTOR, line).text
            assert driver.find_element(By.ID, "alarm-count").text == "1 alarm active"
            alarm_pub.put(json.dumps({**raised, "t": t0 + 2, "seq": 2, "state": "cleared", "cleared": t0 + 2}))
            assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, f"{line}[data-state=cleared]"), 10)
            assert driver.find_element(By.CSS_SELECTOR, line).text.startswith("Cleared at ")
            assert driver.find_element(By.ID, "alarm-count").text == ""

            # the CSV download: the store export's columns, one row per stored part
            with urllib.request.urlopen(f"{web.url}api/{st}/parts.csv", timeout=15) as r:
                assert r.headers["Content-Type"].startswith("text/csv")
                table = list(csv.reader(io.StringIO(r.read().decode())))
            assert table[0][:10] == ["seq", "uid", "boot_id", "id", "station", "t", "time_utc", "delivered", "class",
                                     "decision"]
            assert [row[0] for row in table[1:]] == ["1", "2", "3", "4"]
            assert table[2][-1] == "max_height_mm=2 (min 3, max 40)"
            assert driver.find_element(By.CSS_SELECTOR, f"{card} a.csv").get_attribute("href").endswith(f"/api/{st}/parts.csv")

            # the host's own rule: the station stops sending status -> "gone silent" raised, then cleared
            server.close()
            silent = f"{card} .alarms p.alarm[data-id=station_silent]"
            assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, f"{silent}[data-state=raised]"), 10)
            assert "has gone silent" in driver.find_element(By.CSS_SELECTOR, silent).text
            server = StationServer(edge, st, parts, token=TOKEN, config=lambda: {"station": st}, calibration=lambda: None,
                                   commands={}, status=lambda: {"belt_speed_mm_s": 40.0}, status_period=0.2).start()
            assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, f"{silent}[data-state=cleared]"), 10)

            # a part that passed the gate but could not be measured, then one measured but flagged for review:
            # each in the parts list and (the newest) on the card as the station's words, counted in the header
            assert driver.find_element(By.ID, "part-flags").text == ""
            why_not = 'no laser profile while the gate was dark <img src=x onerror="window.__xss=1">'
            store.add({"class": "unmeasured", "decision": "fail", "not_measured": why_not})
            parts.notify()
            note = f"{card} .part-note"
            assert wait_for(lambda: driver.find_element(By.CSS_SELECTOR, note).text == f"part 5 not measured: {why_not}", 10)
            assert driver.find_element(By.ID, "part-flags").text == "1 not measured"
            look = "gate says 61 mm long, laser 48 mm: <b>check</b>"
            store.add({**record(9.0), "review": look}, dome(9.0), {"pitch_mm": [0.5, 0.5]})
            parts.notify()
            assert wait_for(lambda: driver.find_element(By.CSS_SELECTOR, note).text == f"part 6 for review: {look}", 10)
            assert driver.find_element(By.ID, "part-flags").text == "1 not measured, 1 for review"
            assert wait_for(lambda: len(driver.find_elements(By.CSS_SELECTOR, rows)) == 6, 10)
            top = driver.find_elements(By.CSS_SELECTOR, rows)[:2]      # newest first
            assert [r.get_attribute("class") for r in top] == ["for-review", "unmeasured"]
            assert [r.find_element(By.CSS_SELECTOR, "td.review").text for r in top] == [look, ""]
            assert top[1].find_element(By.CSS_SELECTOR, "td.why").text == f"not measured: {why_not}"
            assert top[1].find_elements(By.TAG_NAME, "td")[4].text == "fail"
            assert not driver.find_elements(By.CSS_SELECTOR, f"{card} table.parts img, {card} .part-note b")
            # a page opened now gets the host's counts with its state
            driver.refresh()
            assert wait_for(lambda: driver.find_element(By.ID, "part-flags").text == "1 not measured, 1 for review", 15)
            assert js("return window.__xss === undefined")
    finally:
        close_all(web, model, server, parts, host, edge, store)

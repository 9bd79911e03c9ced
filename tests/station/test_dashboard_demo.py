"""Issue 13's "done when" for the page, on the running demo (firmware in s51, renderer, edge daemon, dashboard) in
real headless Chromium: a failing part with its reason, the live frame with its stripe, the profile plot, the 3-D
view turning under the mouse, a trend chart with the recipe's limits, an alarm raised and cleared by injecting a
loaded belt; and (issue 14) the demo with both heads: the last part from both side by side, their agreement and the
colour head's hit rate.

Two demo runs: the colour head's renderer (640 x 480 shots) takes so much of two loaded cores that the emulated
belt falls below its set-point, which is the very alarm the first test must see clear."""

import contextlib
import dataclasses
import os
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import close_all, wait_for  # noqa: E402
from browser_util import browser, needs_chromium  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.hil,
              needs_chromium,
              pytest.mark.skipif(shutil.which("s51") is None, reason="s51 not installed (make setup)")]

THIN = {"kind": "cylinder", "x_mm": 3.0, "radius_mm": 17.0, "height_mm": 2.4, "slope_deg": 0.0, "slope_dir_deg": 0.0}
FLAT = {"kind": "cylinder", "x_mm": -4.0, "radius_mm": 17.5, "height_mm": 20.0, "slope_deg": 1.0, "slope_dir_deg": 30.0}
STEEP = {"kind": "cylinder", "x_mm": 0.0, "radius_mm": 18.0, "height_mm": 24.0, "slope_deg": 31.0, "slope_dir_deg": 200.0}
CARD = 'section.station[data-station="demo1"]'


@contextlib.contextmanager
def demo_page(tmp_path, *, colour: bool, port: int, web_port: int, speed_mm_s: float = 45.0):
    """The demo station and its dashboard, the page open in headless Chromium with WebGL: (demo, driver)."""
    from stripeline.host.model import HostModel
    from stripeline.host.web import WebServerThread
    from stripeline.proto.session import open_session
    from stripeline.sim.demo import DemoGeometry, DemoRun, DemoScene

    class Scene(DemoScene):
        def station_config(self, *args, **kwargs):
            # the belt rule a little wider and quicker than the demo's (20 % for 3 s): an emulated belt on a loaded
            # machine wanders by more than 20 % while s51 catches up with the wall clock; a third of the speed is
            # still far outside it
            config = super().station_config(*args, **kwargs)
            config.alarms = dataclasses.replace(config.alarms, speed_tolerance=0.4, speed_hold_s=2.0)
            return config

    scene = Scene(specs=[FLAT, THIN, STEEP] * 20, seed=5, geometry=DemoGeometry(speed_mm_s=speed_mm_s), colour=colour)
    with DemoRun(scene, tmp_path, realtime=True, listen=[f"tcp/127.0.0.1:{port}"]) as demo:
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        model = HostModel(session).start()
        web = WebServerThread(model, "127.0.0.1", web_port)
        try:
            with browser(webgl=True) as driver:
                driver.set_window_size(1400, 1700)
                driver.get(web.url)
                demo.model = model
                yield demo, driver
        finally:
            close_all(web, model, session)


def data(driver, sel: str, key: str) -> str:
    return driver.execute_script(f"const e = document.querySelector('{sel}'); return e ? e.dataset.{key} || '' : ''")


def test_the_demo_page_shows_every_view_and_an_injected_alarm(tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from stripeline.sim import inject

    # the firmware's slowest step above a crawl (22 mm/s): half the frames of the default belt, so a loaded machine
    # keeps the emulated belt at its set-point more easily
    with demo_page(tmp_path, colour=False, port=17491, web_port=18491, speed_mm_s=22.0) as (demo, driver):
        # an alarm raised and cleared: the belt loaded to a third of its speed, then freed (first, while the
        # station has the machine to itself: a loaded machine slows the emulated belt, which is this very alarm)
        v = wait_for(lambda: demo.model.stations.get("demo1"), 20)
        set_point = demo.scene.belt_speed_mm_s
        assert wait_for(lambda: abs(v.last_status.get("belt_speed_mm_s", 0) - set_point) < 0.2 * set_point, 30), \
            f"the belt never reached its set-point {set_point} mm/s (is the machine too loaded for s51 in real time?): " \
            f"{[round(s[1], 1) for s in list(v.speed)[-20:]]}"
        line = f"{CARD} .alarms p.alarm[data-id=belt_speed]"
        inject.belt_load(demo.mcu, 0.33)
        assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, f"{line}[data-state=raised]"), 30)
        text = driver.find_element(By.CSS_SELECTOR, line).text
        assert text.startswith("Warning since ") and "below its set-point" in text, text   # a warning: it still works
        inject.belt_load(demo.mcu, 1.0)
        assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, f"{line}[data-state=cleared]"), 45), \
            f"belt {v.last_status.get('belt_speed_mm_s')} mm/s, speeds {list(v.speed)[-20:]}"
        assert driver.find_element(By.CSS_SELECTOR, line).text.startswith("Cleared at ")
        # a failing part with its reason (the thin one is under the recipe's 3 mm)
        why = lambda: [e.text for e in driver.find_elements(By.CSS_SELECTOR, f"{CARD} table.parts td.why") if e.text]
        assert wait_for(why, 60), "no failing part on the page"
        assert any("max_height_mm" in w and "< min 3.00" in w for w in why()), why()
        # the live frame with its stripe, and the profile plot
        assert wait_for(lambda: int(data(driver, f"{CARD} canvas.frame", "stripe") or 0) > 50, 20)
        assert int(data(driver, f"{CARD} .profile-chart", "points") or 0) > 50
        # the 3-D view of the last part, turned by dragging
        v3 = f"{CARD} canvas.view3d"
        assert wait_for(lambda: int(data(driver, v3, "triangles") or 0) > 100, 20)
        assert data(driver, v3, "gl") in ("webgl", "webgl2")
        before = float(data(driver, v3, "azimuth"))
        ActionChains(driver).move_to_element(driver.find_element(By.CSS_SELECTOR, v3)).click_and_hold() \
            .move_by_offset(-100, 0).release().perform()
        assert abs(float(data(driver, v3, "azimuth")) - before) > 0.2
        # a trend chart with the recipe's limits (the station's config reply carries them)
        trend = f"{CARD} .trend[data-m=max_height_mm]"
        assert wait_for(lambda: data(driver, trend, "limits") == "3,60", 15), data(driver, trend, "limits")
        assert int(data(driver, trend, "points")) >= 2


def test_the_demo_page_shows_both_heads(tmp_path):
    from selenium.webdriver.common.by import By

    with demo_page(tmp_path, colour=True, port=17493, web_port=18493) as (demo, driver):
        # the colour head's map beside the laser's on one scale, their agreement, the colour head's hit rate
        assert wait_for(lambda: driver.execute_script(
            f"const i = document.querySelector('{CARD} img.map-colour'); return i.complete && i.naturalWidth > 0"), 60)
        # (waited for too: a part that comes meanwhile gives the laser's map a new source, loading for a moment)
        assert wait_for(lambda: driver.execute_script(
            f"const i = document.querySelector('{CARD} img.map'); return i.complete && i.naturalWidth > 0"), 10)
        # read in one script: the page re-renders its rows as parts come, so element handles can go stale
        heads = lambda: driver.execute_script(
            f"return [...document.querySelectorAll('{CARD} table.parts tbody tr')]"
            ".map(r => r.lastElementChild ? r.lastElementChild.textContent : '')")
        badge = lambda: driver.execute_script(
            f"const b = document.querySelector('{CARD} .agree-badge'); return b ? b.textContent : ''")
        assert wait_for(lambda: any(h.startswith("both") for h in heads()), 30), heads()
        assert wait_for(lambda: "heads agree" in badge() or "heads DISAGREE" in badge(), 15), badge()
        rows = [r.text for r in driver.find_elements(By.CSS_SELECTOR, f"{CARD} table.agreement tbody tr")]
        assert any(r.startswith("max height mm") for r in rows), rows
        assert wait_for(lambda: "colour head hit rate" in driver.find_element(By.CSS_SELECTOR, f"{CARD} .hit-rate").text, 15)
        if os.environ.get("DASHBOARD_SCREENSHOT"):     # the README's picture (docs/dashboard.md says how)
            driver.save_screenshot(os.environ["DASHBOARD_SCREENSHOT"])

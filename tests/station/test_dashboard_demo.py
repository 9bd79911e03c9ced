"""Issue 13's "done when" for the page, on the running demo (firmware in s51, renderer, edge daemon, dashboard) in
real headless Chromium: a failing part with its reason, the live frame with its stripe, the profile plot, the 3-D
view turning under the mouse, a trend chart with the recipe's limits, an alarm raised and cleared by injecting a
loaded belt, and the last part of both heads side by side with their agreement and the colour head's hit rate (issue 14)."""

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import wait_for  # noqa: E402
from test_station_browser import CHROMEDRIVER, chrome  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.hil,
              pytest.mark.skipif(not Path(CHROMEDRIVER).exists(), reason="chromedriver not installed (make setup)"),
              pytest.mark.skipif(shutil.which("s51") is None, reason="s51 not installed (make setup)")]

THIN = {"kind": "cylinder", "x_mm": 3.0, "radius_mm": 17.0, "height_mm": 2.4, "slope_deg": 0.0, "slope_dir_deg": 0.0}
FLAT = {"kind": "cylinder", "x_mm": -4.0, "radius_mm": 17.5, "height_mm": 20.0, "slope_deg": 1.0, "slope_dir_deg": 30.0}
STEEP = {"kind": "cylinder", "x_mm": 0.0, "radius_mm": 18.0, "height_mm": 24.0, "slope_deg": 31.0, "slope_dir_deg": 200.0}


def test_the_demo_page_shows_every_view_and_an_injected_alarm(tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from stripeline.host.model import HostModel
    from stripeline.host.web import WebServerThread
    from stripeline.proto.session import close_session, open_session
    from stripeline.sim import inject
    from stripeline.sim.demo import DemoGeometry, DemoRun, DemoScene

    scene = DemoScene(specs=[FLAT, THIN, STEEP] * 20, seed=5, geometry=DemoGeometry(speed_mm_s=45.0), colour=True)
    port = 17491
    card = 'section.station[data-station="demo1"]'
    with DemoRun(scene, tmp_path, realtime=True, listen=[f"tcp/127.0.0.1:{port}"]) as demo:
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        model = HostModel(session).start()
        web = WebServerThread(model, "127.0.0.1", 18491)
        driver = None
        js = lambda script: driver.execute_script(script)      # noqa: E731
        data = lambda sel, key: js(f"const e = document.querySelector('{sel}'); return e ? e.dataset.{key} || '' : ''")  # noqa: E731
        try:
            with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
                driver = chrome(profile, webgl=True)
                driver.set_window_size(1400, 1700)
                driver.get(web.url)
                # a failing part with its reason (the thin one is under the recipe's 3 mm)
                why = lambda: [e.text for e in driver.find_elements(By.CSS_SELECTOR, f"{card} table.parts td.why") if e.text]
                assert wait_for(why, 60), "no failing part on the page"
                assert any("max_height_mm" in w and "< min 3.00" in w for w in why()), why()
                # the live frame with its stripe, and the profile plot
                assert wait_for(lambda: int(data(f"{card} canvas.frame", "stripe") or 0) > 50, 20)
                assert int(data(f"{card} .profile-chart", "points") or 0) > 50
                # the 3-D view of the last part, turned by dragging
                v3 = f"{card} canvas.view3d"
                assert wait_for(lambda: int(data(v3, "triangles") or 0) > 100, 20)
                assert data(v3, "gl") in ("webgl", "webgl2")
                before = float(data(v3, "azimuth"))
                ActionChains(driver).move_to_element(driver.find_element(By.CSS_SELECTOR, v3)).click_and_hold() \
                    .move_by_offset(-100, 0).release().perform()
                assert abs(float(data(v3, "azimuth")) - before) > 0.2
                # a trend chart with the recipe's limits (the station's config reply carries them)
                trend = f"{card} .trend[data-m=max_height_mm]"
                assert wait_for(lambda: data(trend, "limits") == "3,60", 15), data(trend, "limits")
                assert int(data(trend, "points")) >= 2
                # both heads: the colour head's map beside the laser's on one scale, their agreement, its hit rate
                assert wait_for(lambda: js(f"const i = document.querySelector('{card} img.map-colour'); "
                                           "return i.complete && i.naturalWidth > 0"), 30)
                heads = lambda: [r.find_elements(By.TAG_NAME, "td")[-1].text for r in
                                 driver.find_elements(By.CSS_SELECTOR, f"{card} table.parts tbody tr")]
                assert wait_for(lambda: any(h.startswith("both") for h in heads()), 30), heads()
                assert wait_for(lambda: "colour head hit rate" in driver.find_element(
                    By.CSS_SELECTOR, f"{card} .hit-rate").text, 15)
                assert wait_for(lambda: "heads agree" in driver.find_element(By.CSS_SELECTOR, f"{card} .agree-badge").text
                                or "DISAGREE" in driver.find_element(By.CSS_SELECTOR, f"{card} .agree-badge").text, 15)
                assert driver.find_elements(By.CSS_SELECTOR, f"{card} table.agreement tbody tr")
                # an alarm raised and cleared: the belt loaded to a third of its speed, then freed
                line = f"{card} .alarms p.alarm[data-id=belt_speed]"
                inject.belt_load(demo.mcu, 0.33)
                assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, f"{line}[data-state=raised]"), 30)
                text = driver.find_element(By.CSS_SELECTOR, line).text
                assert text.startswith("Warning since ") and "below its set-point" in text, text   # a warning: it still works
                if os.environ.get("DASHBOARD_SCREENSHOT"):     # the README's picture (docs/dashboard.md says how)
                    driver.save_screenshot(os.environ["DASHBOARD_SCREENSHOT"])
                inject.belt_load(demo.mcu, 1.0)
                v = model.stations["demo1"]
                assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, f"{line}[data-state=cleared]"), 45), \
                    f"belt {v.last_status.get('belt_speed_mm_s')} mm/s, speeds {list(v.speed)[-20:]}"
                assert driver.find_element(By.CSS_SELECTOR, line).text.startswith("Cleared at ")
                driver.save_screenshot(str(tmp_path / "dashboard.png"))
                driver.quit()
                driver = None
        finally:
            if driver is not None:
                driver.quit()
            web.close()
            model.close()
            close_session(session)

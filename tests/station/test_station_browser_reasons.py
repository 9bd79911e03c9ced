"""The dashboard in real headless Chromium says why a part failed (limit, measured value, bound), counts rejects
from the station's status, shows the MCU's latched faults by name, and keeps one height legend for every part."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import TOKEN, close_all, wait_for  # noqa: E402
from browser_util import browser, needs_chromium  # noqa: E402

from stripeline.edge.parts.recipe import Recipe  # noqa: E402
from stripeline.edge.publish import PartPublisher, StationServer  # noqa: E402
from stripeline.edge.store import PartStore  # noqa: E402
from stripeline.host.model import HostModel  # noqa: E402
from stripeline.host.web import WebServerThread  # noqa: E402
from stripeline.proto.session import open_session  # noqa: E402



def test_the_fixed_scale_is_the_default_recipes_height_limit():
    """picture.SCALE_MM is documented as belt to the default recipe's max_height_mm limit: keep them one."""
    from stripeline.host.picture import SCALE_MM

    assert SCALE_MM == (0.0, Recipe.default().limits["max_height_mm"].maximum)


def part(recipe, height, *, cls="flat", model_id="rules:default:0123abcd", probability=1.0):
    """A part record as the edge makes it: measurements, the recipe's decision and its failed limits, and
    which classifier named it (the rules, or a learned model) with what probability."""
    m = {"max_height_mm": height, "mean_height_mm": height * 0.9, "top_range_mm": 0.1, "slope_deg": 1.0,
         "volume_mm3": 100.0, "footprint_mm2": 500.0}
    failed = recipe.limit_failures(m, cls)
    return {"class": cls, "decision": "fail" if failed else "pass", "failed_limits": failed,
            "model_id": model_id, "probability": probability, **m}


def test_limit_failures_carry_value_and_bound_as_plain_json():
    import json

    recipe = Recipe.default()
    m = part(recipe, 20.0) | {"footprint_mm2": 50.0}
    failed = recipe.limit_failures(m, "flat")
    assert failed == [{"limit": "footprint_mm2", "value": 50.0, "min": 100.0, "max": None}]
    assert json.loads(json.dumps(failed, allow_nan=False)) == failed      # no Infinity on the wire
    assert recipe.failed_limits(m, "flat") == ["footprint_mm2"]
    assert recipe.limit_failures(part(recipe, 20.0), "flat") == []


@pytest.mark.browser
@needs_chromium
def test_failing_part_shows_its_reason_rejects_count_and_the_legend_is_fixed(tmp_path):
    from selenium.webdriver.common.by import By

    recipe = Recipe.default()
    low = recipe.limits["max_height_mm"].minimum        # the default recipe refuses parts lower than this
    ep = "tcp/127.0.0.1:17436"
    store = PartStore(tmp_path / "p.sqlite", "why1")
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    status = {"belt_speed_mm_s": 120.0, "counters": {"rejects_scheduled": 0, "rejects_late": 0},
              "mcu": {"faults_latched": 0x00, "rejects_fired": 0}}
    parts = PartPublisher(edge, "why1", store).start()
    server = StationServer(edge, "why1", parts, token=TOKEN, config=lambda: {"station": "why1"},
                           calibration=lambda: {"image_size": [752, 480]}, status=lambda: status,
                           commands={}, status_period=0.2).start()
    model = HostModel(host).start()
    web = WebServerThread(model, "127.0.0.1", 18437)
    card = 'section.station[data-station="why1"]'

    def send(height, **who):
        rec = part(recipe, height, **who)
        if rec["decision"] == "fail":
            status["counters"]["rejects_scheduled"] += 1
        store.add(rec, np.full((20, 30), height, np.float32), {"pitch_mm": [0.2, 0.2]})
        parts.notify()
        return rec

    def legend():
        return (driver.find_element(By.CSS_SELECTOR, f"{card} .scale").text,
                driver.find_element(By.CSS_SELECTOR, f"{card} .scale").get_attribute("data-hi"))

    def map_pixel():
        return driver.execute_script(
            "const i=document.querySelector('section[data-station=why1] img.map');"
            "if(!i.complete||!i.naturalWidth) return null; const c=document.createElement('canvas');"
            "c.width=i.naturalWidth; c.height=i.naturalHeight; const g=c.getContext('2d'); g.drawImage(i,0,0);"
            "return Array.from(g.getImageData(5,5,1,1).data.slice(0,3)).join(',') + '@' + i.src;")

    try:
        assert wait_for(lambda: parts.has_subscribers, 10)
        with browser() as driver:
            driver.get(web.url)
            assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, card), 15)
            # a 2.5 mm part: below the recipe's min height, so it fails, and the page says which limit and why
            bad = send(2.5)
            assert bad["decision"] == "fail" and low > 2.5
            rows = f"{card} table.parts tbody tr"
            assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, rows), 15)
            why = driver.find_element(By.CSS_SELECTOR, f"{rows} td.why").text
            assert why == f"max_height_mm 2.50 < min {low:.2f}", why
            assert wait_for(lambda: map_pixel() is not None and "seq=1" in map_pixel(), 15)
            legend_low, pixel_low = legend(), map_pixel().split("@")[0]
            caption = driver.find_element(By.CSS_SELECTOR, f"{card} .hm-caption").text
            assert caption.endswith("heights 2.50 to 2.50 mm, 6.0 × 4.0 mm (x × y)"), caption
            assert legend_low[1] == f"{recipe.limits['max_height_mm'].maximum:g}" and legend_low[0].split("\n")[0] == "60 mm", legend_low
            # the reject counter: failed parts seen, the station's scheduled rejects
            assert wait_for(lambda: driver.find_element(By.CSS_SELECTOR, f"{card} .rejects .scheduled").text == "1", 10)
            assert driver.find_element(By.CSS_SELECTOR, f"{card} .rejects .failed").text == "1"
            # a 20 mm part passes (no reason), and the legend does not move; its picture is brighter
            good = send(20.0, model_id="default_model-484524afc5dd", probability=0.93)
            assert good["decision"] == "pass"
            assert wait_for(lambda: len(driver.find_elements(By.CSS_SELECTOR, rows)) == 2, 15)
            assert driver.find_elements(By.CSS_SELECTOR, f"{rows} td.why")[0].text == ""
            # which classifier named each part, with its probability: the model for the newest, the rules before
            by = driver.find_elements(By.CSS_SELECTOR, f"{rows} td.by")
            assert [b.text for b in by] == ["model", "rules"], [b.text for b in by]
            assert by[0].get_attribute("title") == "default_model-484524afc5dd"
            assert driver.find_elements(By.CSS_SELECTOR, rows)[0].find_elements(By.TAG_NAME, "td")[3].text == "0.93"
            assert wait_for(lambda: (map_pixel() or "").endswith("seq=2"), 15)
            assert legend() == legend_low
            assert map_pixel().split("@")[0] != pixel_low
            # a second failing part counts again; one too tall says which bound it broke
            assert send(70.0)["decision"] == "fail"
            assert wait_for(lambda: len(driver.find_elements(By.CSS_SELECTOR, rows)) == 3, 15)
            assert driver.find_elements(By.CSS_SELECTOR, f"{rows} td.why")[0].text == "max_height_mm 70.00 ≥ max 60.00"
            assert wait_for(lambda: driver.find_element(By.CSS_SELECTOR, f"{card} .rejects .failed").text == "2", 15)
            assert wait_for(lambda: driver.find_element(By.CSS_SELECTOR, f"{card} .rejects .scheduled").text == "2", 10)
            # the MCU latches heartbeat and jam: shown by name, not as hex
            status["mcu"] = {"faults_latched": 0x03, "rejects_fired": 2}
            assert wait_for(lambda: driver.find_element(By.CSS_SELECTOR, f"{card} .mcu-faults").text
                            == "MCU faults: heartbeat lost, jam", 10)
            assert driver.find_element(By.CSS_SELECTOR, f"{card} .rejects .fired").text == "2"
    finally:
        close_all(web, model, server, parts, host, edge, store)

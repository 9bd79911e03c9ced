"""The web dashboard in real headless Chromium: loads, shows parts live as they are measured, refuses a command
without the token, shows a station going offline."""

import sys
import threading
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from browser_util import browser, needs_chromium  # noqa: E402
from station_util import TOKEN, close_all, edge_publisher, wait_for  # noqa: E402

from stripeline.proto.session import close_session, open_session  # noqa: E402
from stripeline.edge.store import PartStore  # noqa: E402
from stripeline.host.model import HostModel  # noqa: E402
from stripeline.host.web import WebServerThread  # noqa: E402

pytestmark = pytest.mark.browser


@needs_chromium
def test_dashboard_in_headless_chromium(tmp_path):
    from selenium.webdriver.common.by import By

    ep = "tcp/127.0.0.1:17430"
    store = PartStore(tmp_path / "p.sqlite", "web1")
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    pub = edge_publisher(edge, "web1", store)
    # a second station on the same network: one dashboard shows both
    store2 = PartStore(tmp_path / "p2.sqlite", "web0")
    pub2 = edge_publisher(edge, "web0", store2)
    store2.add({"class": "flat", "decision": "pass", "max_height_mm": 4.0}, np.zeros((3, 3), np.float32))
    pub2.notify()
    model = HostModel(host).start()
    web = WebServerThread(model, "127.0.0.1", 18431)
    stop_feed = threading.Event()

    def feed():  # parts keep arriving while the page is open, as on a running line
        rng = np.random.default_rng(1)
        for i in range(200):
            if stop_feed.wait(0.25):
                return
            h = float(rng.uniform(2, 9))
            store.add({"class": ["flat", "low_slope", "steep_slope"][i % 3], "decision": "pass" if i % 4 else "fail",
                       "max_height_mm": h, "probability": 0.97},
                      np.linspace(0, h, 40 * 30, dtype=np.float32).reshape(30, 40), {"pitch_mm": [0.2, 0.2]})
            pub.notify()

    feeder = threading.Thread(target=feed, daemon=True)
    try:
        with browser() as driver:
            driver.get(web.url)
            assert "stripeline" in driver.title
            feeder.start()
            card = wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, 'section.station[data-station="web1"]'), 15)
            assert card, "the station's card never appeared"
            assert wait_for(lambda: [c.get_attribute("data-station") for c in
                                     driver.find_elements(By.CSS_SELECTOR, "section.station")] == ["web0", "web1"], 15)
            assert wait_for(lambda: driver.find_elements(
                By.CSS_SELECTOR, 'section.station[data-station="web0"] table.parts tbody tr'), 15)
            web1 = 'section.station[data-station="web1"]'
            assert wait_for(lambda: "online" in driver.find_element(By.CSS_SELECTOR, f"{web1} .badge").text, 10)
            rows = wait_for(lambda: len(driver.find_elements(By.CSS_SELECTOR, f"{web1} table.parts tbody tr")) >= 3, 15)
            assert rows, "parts did not appear live"
            first = driver.find_elements(By.CSS_SELECTOR, f"{web1} table.parts tbody tr")[0]
            seq_before = int(first.get_attribute("data-seq"))
            assert wait_for(lambda: int(driver.find_elements(By.CSS_SELECTOR, f"{web1} table.parts tbody tr")[0]
                                        .get_attribute("data-seq")) > seq_before, 10), "no new part without reload"
            # the height map image loads and the colour scale is labelled
            assert wait_for(lambda: driver.execute_script(
                "const i=document.querySelector('section[data-station=web1] img.map'); return i.complete && i.naturalWidth > 0"), 10)
            assert driver.find_element(By.CSS_SELECTOR, f"{web1} .scale .hi").text.endswith("mm")
            # a command without the token is refused, and nothing reaches the station's handler
            driver.find_element(By.CSS_SELECTOR, f"{web1} button.cmd-stop").click()
            result = wait_for(lambda: (lambda t: t if "refused" in t else None)(
                driver.find_element(By.CSS_SELECTOR, f"{web1} .cmd-result").text), 10)
            assert result and "token" in result
            assert pub.calls == []
            # with the token it goes through
            driver.find_element(By.ID, "token").send_keys(TOKEN)
            driver.find_element(By.CSS_SELECTOR, f"{web1} button.cmd-start").click()
            assert wait_for(lambda: driver.find_element(By.CSS_SELECTOR, f"{web1} .cmd-result").text == "start: done", 10)
            assert [c[0] for c in pub.calls] == ["start"]
            # the station goes away: the page says so without a reload
            stop_feed.set()
            pub.close()
            pub2.close()
            close_session(edge)
            assert wait_for(lambda: "offline" in driver.find_element(By.CSS_SELECTOR, f"{web1} .badge").text, 20)
    finally:
        stop_feed.set()
        close_all(web, model, host, edge, store, store2)


@needs_chromium
def test_markup_published_by_anyone_is_shown_as_text_and_never_runs(tmp_path):
    """Stored XSS (issue 12 item 1): anyone who can publish on stripeline/<station>/status or part put status values
    into the page's HTML; now every value is text, and the page's CSP would refuse inline script anyway."""
    import json
    import time

    from selenium.webdriver.common.by import By

    ep = "tcp/127.0.0.1:17432"
    forger = open_session(listen=[ep])
    host = open_session(connect=[ep])
    model = HostModel(host).start()
    web = WebServerThread(model, "127.0.0.1", 18433)
    img = '<img src=x onerror="window.__xss=(window.__xss||0)+1">'
    try:
        status_pub = forger.declare_publisher("stripeline/xss1/status")
        part_pub = forger.declare_publisher("stripeline/xss1/part")
        assert wait_for(lambda: status_pub.matching_status.matching and part_pub.matching_status.matching)
        with browser() as driver:
            driver.get(web.url)
            for i in range(5):
                status_pub.put(json.dumps({"station": "xss1", "t": time.time(), "parts": img, "pending": 1,
                                           "faults": [img, "<script>window.__xss=99</script>"],
                                           "counters": {"frames_captured": 3}}))
                part_pub.put(json.dumps({"id": "<b id=boldid>bold</b>", "station": "xss1", "seq": i + 1,
                                         "t": time.time(), "class": img, "decision": "pass"}))
                time.sleep(0.2)
            card = 'section.station[data-station="xss1"]'
            assert wait_for(lambda: img in driver.find_element(By.CSS_SELECTOR, f"{card} table.health").text, 15)
            assert wait_for(lambda: len(driver.find_elements(By.CSS_SELECTOR, f"{card} table.parts tbody tr")) == 5, 10)
            assert img in driver.find_element(By.CSS_SELECTOR, f"{card} .faults").text
            assert img in driver.find_element(By.CSS_SELECTOR, f"{card} table.parts").text
            assert img in driver.find_element(By.CSS_SELECTOR, f"{card} table.counts").text
            assert "<b id=boldid>bold</b>" in driver.find_element(By.CSS_SELECTOR, f"{card} table.parts").text
            time.sleep(0.5)   # an onerror would have fired by now
            assert driver.execute_script("return window.__xss === undefined")
            assert driver.find_elements(By.CSS_SELECTOR, f"{card} table img, {card} .faults img, #boldid") == []
    finally:
        close_all(web, model, host, forger)


@needs_chromium
def test_the_page_shows_parts_of_a_store_that_restarted_at_seq_1(tmp_path):
    """The page de-duplicated by seq: a station whose store starts again at seq 1 had its new parts hidden. Now by
    part identity (uid): all shown, newest first; and a forged part from a host with the station's key is refused
    and the header says so."""
    import json
    import time

    from selenium.webdriver.common.by import By

    from stripeline.edge.publish import PartPublisher

    key = bytes.fromhex("11" * 32)
    ep = "tcp/127.0.0.1:17434"
    edge = open_session(listen=[ep])
    host = open_session(connect=[ep])
    model = HostModel(host, keys={"re1": key}).start()
    web = WebServerThread(model, "127.0.0.1", 18435)
    stores = []
    try:
        with browser() as driver:
            driver.get(web.url)
            rows = 'section.station[data-station="re1"] table.parts tbody tr'
            for name, cls in (("a", "flat"), ("b", "steep")):
                store = PartStore(tmp_path / f"{name}.sqlite", "re1")
                stores.append(store)
                parts = PartPublisher(edge, "re1", store, key=key).start()
                assert wait_for(lambda: parts.has_subscribers)
                for _ in range(2):
                    store.add({"class": cls, "decision": "pass", "max_height_mm": 3.0})
                    parts.notify()
                    time.sleep(0.05)
                n = 2 * len(stores)
                assert wait_for(lambda: len(driver.find_elements(By.CSS_SELECTOR, rows)) == n, 15), name
                parts.close()
            cells = [[td.text for td in r.find_elements(By.CSS_SELECTOR, "td")][:3]
                     for r in driver.find_elements(By.CSS_SELECTOR, rows)]
            assert [(c[0], c[2]) for c in cells] == [("2", "steep"), ("1", "steep"), ("2", "flat"), ("1", "flat")]
            forger = edge.declare_publisher("stripeline/re1/part")
            forger.put(json.dumps({"id": "f", "station": "re1", "seq": 9, "t": time.time(), "class": "flat",
                                   "decision": "fail"}))
            assert wait_for(lambda: "1 unsigned or forged" in driver.find_element(By.ID, "refused").text, 10)
            assert len(driver.find_elements(By.CSS_SELECTOR, rows)) == 4
            assert "signed parts checked" in driver.find_element(
                By.CSS_SELECTOR, 'section.station[data-station="re1"] .signing').text
    finally:
        close_all(web, model, host, edge, *stores)

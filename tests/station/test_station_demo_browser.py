"""`stripeline demo` as a user runs it (its own process: firmware in s51, renderer, edge, dashboard), driven in
headless Chromium: the page loads from the printed URL, parts appear as the demo runs, a command without the
token is refused, and Stop with the token stops the belt (the page shows the station no longer running)."""

import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import wait_for  # noqa: E402
from browser_util import browser, needs_chromium  # noqa: E402

from stripeline.sim.demo import DEMO_TOKEN  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.browser, pytest.mark.hil,
              needs_chromium]


def test_demo_in_headless_chromium():
    from selenium.webdriver.common.by import By

    exe = REPO / ".venv" / "bin" / "stripeline"
    cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "stripeline"]),
           "demo", "--duration", "150", "--port", "18433", "-l", "tcp/127.0.0.1:17471", "--speed", "40"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(line) for line in proc.stdout], daemon=True).start()
    try:
        url = wait_for(lambda: next((m.group(1) for m in map(re.compile(r"dashboard: (http://\S+)").search, lines) if m), None), 60)
        assert url, "the demo printed no dashboard URL:\n" + "".join(lines)
        with browser() as driver:
            driver.get(url)
            assert "stripeline" in driver.title
            rows = lambda: driver.find_elements(By.CSS_SELECTOR, 'section.station[data-station="demo1"] table.parts tbody tr')
            assert wait_for(lambda: len(rows()) >= 2, 90), "no parts on the page:\n" + "".join(lines)
            assert "online" in driver.find_element(By.CSS_SELECTOR, "section.station .badge").text
            classes = {r.find_elements(By.TAG_NAME, "td")[2].text for r in rows()}
            assert classes <= {"flat", "low-slope", "steep-slope"}
            assert wait_for(lambda: driver.execute_script(
                "const i=document.querySelector('img.map'); return i.complete && i.naturalWidth > 0"), 20)
            # without the token: refused, and the belt keeps running
            driver.find_element(By.CSS_SELECTOR, "button.cmd-stop").click()
            assert wait_for(lambda: "refused" in driver.find_element(By.CSS_SELECTOR, ".cmd-result").text, 15)
            health = lambda: driver.find_element(By.CSS_SELECTOR, "table.health").text
            assert re.search(r"running\s+true", health())
            n_before = len(rows())
            # with the token: stopped; the health table says so
            driver.find_element(By.ID, "token").send_keys(DEMO_TOKEN)
            driver.find_element(By.CSS_SELECTOR, "button.cmd-stop").click()
            assert wait_for(lambda: driver.find_element(By.CSS_SELECTOR, ".cmd-result").text == "stop: done", 15)
            assert wait_for(lambda: re.search(r"running\s+false", health()), 10)
            assert wait_for(lambda: re.search(r"belt speed mm s\s+0\.0", health()), 15), health()
            assert len(rows()) >= n_before
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, "".join(lines)
    assert re.search(r"demo: \d+ parts", "".join(lines))

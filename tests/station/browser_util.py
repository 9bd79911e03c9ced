"""Headless Chromium for the dashboard tests: one home for its flags, its throw-away profile and its quitting."""

import contextlib
import shutil
import tempfile
from pathlib import Path

import pytest

CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(not Path(CHROMEDRIVER).exists(),
                                    reason="chromedriver not installed (make setup installs it)")


def chrome(profile_dir, *, webgl=False):
    """Headless Chromium; `webgl`: with WebGL on the software rasteriser (SwiftShader) for the 3-D view."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    # the 3-D view gets WebGL from SwiftShader; the page itself is rastered and composited without it (cheaper)
    gl = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-gpu-rasterization",
          "--disable-gpu-compositing") if webgl else ("--disable-gpu",)
    for flag in ("--headless", "--no-sandbox", *gl, "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--user-data-dir={profile_dir}"):
        opts.add_argument(flag)
    if CHROMIUM:
        opts.binary_location = CHROMIUM
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


@contextlib.contextmanager
def browser(*, webgl=False, size=None):
    """A headless Chromium in a profile folder of its own, quit (and the folder removed) however the block ends."""
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        driver = chrome(profile, webgl=webgl)
        try:
            if size is not None:
                driver.set_window_size(*size)
            yield driver
        finally:
            driver.quit()

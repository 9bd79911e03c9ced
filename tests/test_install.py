"""Each part installs alone: proto+host and proto+edge, non-editable, each into a fresh venv, then its commands
and a smoke test there (the host against a Zenoh peer this test runs, the edge on a recording it renders)."""

import json
import re
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from stripeline.edge.commands import COMMANDS as EDGE_COMMANDS
from stripeline.host.commands import COMMANDS as HOST_COMMANDS
from stripeline.proto.keys import StationKeys
from stripeline.proto.session import close_session, open_session
from stripeline.sim.commands import COMMANDS as SIM_COMMANDS

pytestmark = pytest.mark.install
REPO = Path(__file__).resolve().parents[1]
HEAVY = ("numpy", "cv2", "scipy", "onnxruntime")
SIZES = REPO / "out" / "install-sizes.json"
ZENOH_EP = "tcp/127.0.0.1:17492"
WEB_PORT = 18492


def run(cmd, timeout=120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, **kw)


def install_alone(tmp_path: Path, parts: tuple[str, ...]) -> Path:
    """A fresh venv with only `parts` installed from copies of the tree (so nothing but declared files goes in)."""
    for part in parts:
        shutil.copytree(REPO / part, tmp_path / part,
                        ignore=shutil.ignore_patterns("*.egg-info", "build", "__pycache__", "*.pyc", "_peaks_kernel*"))
    venv = tmp_path / "venv"
    made = run([sys.executable, "-m", "venv", venv], timeout=120)
    assert made.returncode == 0, made.stderr
    pip = run([venv / "bin" / "python", "-m", "pip", "install", "-q", "--disable-pip-version-check",
               "-c", REPO / "requirements.lock", *[tmp_path / p for p in parts]], timeout=600)
    assert pip.returncode == 0, f"pip install {' '.join(parts)} failed:\n{pip.stdout[-3000:]}\n{pip.stderr[-3000:]}"
    return venv


def site_packages_mb(venv: Path) -> int:
    [site] = (venv / "lib").glob("python3*/site-packages")
    return int(run(["du", "-sm", site]).stdout.split()[0])


def report_size(name: str, venv: Path) -> int:
    mb = site_packages_mb(venv)
    sizes = json.loads(SIZES.read_text()) if SIZES.is_file() else {}
    sizes[name] = mb
    SIZES.parent.mkdir(exist_ok=True)
    SIZES.write_text(json.dumps(sizes, indent=1) + "\n")
    print(f"\ninstalled alone: {name}: site-packages {mb} MB (du -sm; {SIZES.relative_to(REPO)})")
    return mb


def command_words(venv: Path) -> set[str]:
    """The command words `stripeline --help` lists in this venv."""
    out = run([venv / "bin" / "stripeline", "--help"])
    assert out.returncode == 0, out.stderr
    return set(re.findall(r"^    ([a-z][\w-]*)(?:\s|$)", out.stdout, re.M))


def assert_not_importable(venv: Path, module: str) -> None:
    out = run([venv / "bin" / "python", "-c", f"import {module}"])
    assert out.returncode != 0 and f"No module named '{module}'" in out.stderr, (module, out.stderr)


# ---- the host part --------------------------------------------------------------------------------------

PART = {"id": "inst1-00000000000a", "station": "inst1", "seq": 1, "t": 0.0, "class": "flat", "decision": "pass",
        "max_height_mm": 4.25, "volume_mm3": 1200.0, "probability": 0.99}
HM_META = {"seq": 1, "id": PART["id"], "shape": [3, 4], "dtype": "<f4", "pitch_mm": [0.2, 0.2]}


class OnePartStation:
    """A Zenoh peer on loopback that says one part over and over (the host takes each seq once), with status."""

    def __init__(self) -> None:
        keys = StationKeys("inst1")
        self.session = open_session(listen=[ZENOH_EP])
        self.token = self.session.liveliness().declare_token(keys.alive)
        self.pubs = {k: self.session.declare_publisher(getattr(keys, k)) for k in ("part", "heightmap", "status")}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._say, daemon=True)
        self._thread.start()

    def _say(self) -> None:
        cells = struct.pack("<12f", *[0.5 * i for i in range(11)], float("nan"))
        while not self._stop.wait(0.2):
            now = time.time()
            self.pubs["status"].put(json.dumps({"station": "inst1", "t": now, "running": True, "belt_speed_mm_s": 30.0}))
            self.pubs["heightmap"].put(cells, attachment=json.dumps(HM_META))
            self.pubs["part"].put(json.dumps(PART | {"t": now}))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for pub in self.pubs.values():
            pub.undeclare()
        self.token.undeclare()
        close_session(self.session)


def get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=5) as reply:
        return reply.read()


def until(predicate, timeout: float):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            value = predicate()
        except OSError:       # the server is not up yet
            value = None
        if value:
            return value
        time.sleep(0.2)
    return None


def test_host_installs_alone_without_opencv_scipy_numpy_onnxruntime(tmp_path):
    venv = install_alone(tmp_path, ("proto", "host"))
    report_size("proto+host", venv)
    exe = venv / "bin" / "stripeline"

    words = command_words(venv)
    assert set(HOST_COMMANDS) <= words
    assert not words & (set(EDGE_COMMANDS) | set(SIM_COMMANDS)), words
    helped = run([exe, "host", "--help"])
    assert helped.returncode == 0 and "web" in helped.stdout and "watch" in helped.stdout

    # nothing heavy is installed, and importing every host module pulls none of it in
    probe = ("import importlib.util, sys; import stripeline.host.cli, stripeline.host.model, stripeline.host.web, "
             "stripeline.host.watch, stripeline.host.picture, stripeline.proto.payloads; "
             f"heavy = {HEAVY!r}; print([m for m in heavy if m in sys.modules], "
             "[m for m in heavy if importlib.util.find_spec(m) is not None])")
    probed = run([venv / "bin" / "python", "-c", probe])
    assert probed.returncode == 0, probed.stderr
    assert probed.stdout.strip() == "[] []"
    for module in ("stripeline.sim", "stripeline.edge"):
        assert_not_importable(venv, module)

    station = OnePartStation()
    web = None
    try:
        watched = run([exe, "host", "watch", "--duration", "3", "-e", ZENOH_EP], timeout=60)
        assert watched.returncode == 0, watched.stderr
        assert re.search(r"inst1 #1\s+flat\s+pass\s+max\s+4\.25 mm", watched.stdout), watched.stdout
        assert len(re.findall(r"inst1 #1 ", watched.stdout)) == 1        # said over and over, taken once
        assert re.search(r"inst1 ONLINE\s+speed\s+30\.0 mm/s", watched.stdout), watched.stdout

        # the web dashboard: its page (package data), its state, the height map drawn without OpenCV
        web = subprocess.Popen([exe, "host", "web", "--port", str(WEB_PORT), "-e", ZENOH_EP],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        lines: list[str] = []
        threading.Thread(target=lambda: lines.extend(web.stdout), daemon=True).start()
        base = f"http://127.0.0.1:{WEB_PORT}"
        page = until(lambda: get(base + "/"), 30)
        assert page and b"<title>stripeline dashboard</title>" in page, "".join(lines)

        def state():
            stations = json.loads(get(base + "/api/state"))["stations"]
            return stations and stations[0]["parts"] and stations[0]["heightmap"] and stations[0]

        seen = until(state, 20)
        assert seen, "".join(lines)
        assert seen["station"] == "inst1" and [p["seq"] for p in seen["parts"]] == [1]
        assert seen["heightmap"]["min_mm"] == 0.0 and seen["heightmap"]["max_mm"] == 5.0
        assert get(f"{base}/api/inst1/heightmap.png").startswith(b"\x89PNG\r\n\x1a\n")
        assert get(f"{base}/api/colorscale.png").startswith(b"\x89PNG\r\n\x1a\n")
        web.send_signal(signal.SIGINT)                # Ctrl-C: the dashboard stops cleanly
        assert web.wait(30) == 0, "".join(lines)
        web = None
    finally:
        if web is not None:
            web.kill()
            web.wait()
        station.close()


# ---- the edge part --------------------------------------------------------------------------------------

def test_edge_installs_alone_and_replays_a_recording(tmp_path):
    from stripeline.sim.laser_parts import PartSpec
    from stripeline.sim.laser_scene import BeltMotion, paper_calibration, write_scan

    venv = install_alone(tmp_path, ("proto", "edge"))
    report_size("proto+edge", venv)
    exe = venv / "bin" / "stripeline"

    words = command_words(venv)
    assert set(EDGE_COMMANDS) <= words
    assert not words & ((set(HOST_COMMANDS) | set(SIM_COMMANDS)) - set(EDGE_COMMANDS)), words
    helped = run([exe, "replay", "--help"])
    assert helped.returncode == 0 and "--out" in helped.stdout
    for module in ("stripeline.sim", "stripeline.host"):
        assert_not_importable(venv, module)
    # pip built the C peak kernel into the install (edge/setup.py); nothing is compiled at first use
    kernel = run([venv / "bin" / "python", "-m", "stripeline.edge.laser.native"], cwd=tmp_path)
    assert kernel.returncode == 0 and "site-packages/stripeline/edge/laser/_peaks_kernel." in kernel.stdout, kernel

    # a short recording rendered here (the simulators are not in that venv), replayed there
    recording = tmp_path / "rec"
    parts = [PartSpec("cylinder", x_mm=3.0, y_mm=25.0, radius_mm=12.0, height_mm=16.0, slope_deg=20.0, slope_dir_deg=0.0)]
    truth = write_scan(recording, paper_calibration(), parts, BeltMotion(speed_mm_s=45.0, wobble=0.3, seed=5),
                       length_mm=45.0)
    out = tmp_path / "out"
    replayed = run([exe, "replay", recording, "--out", out, "--quiet"], timeout=120)
    assert replayed.returncode == 0, replayed.stderr
    scan = json.loads((out / "scan.json").read_text())
    assert [p["class"] for p in scan["parts"]] == [p["class"] for p in truth["parts"]] == ["low-slope"]
    assert abs(scan["parts"][0]["max_height_mm"] - truth["parts"][0]["max_height_mm"]) <= 0.1

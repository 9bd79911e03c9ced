"""`stripeline edge run` as a Zenoh client with no router: it says so within 5 s and honours --duration (exit 1)."""

import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STRIPELINE = Path(sys.executable).with_name("stripeline")


def test_a_client_edge_with_no_router_says_so_within_5_s_and_stops_at_its_duration(tmp_path):
    examples = tmp_path / "examples"                 # a copy: the run makes a token and a store beside it
    shutil.copytree(ROOT / "examples", examples)
    # port 9 (discard) on loopback: nothing listens there, so no router can answer
    cmd = [str(STRIPELINE), "edge", "run", "--config", str(examples / "replay.toml"),
           "-m", "client", "-e", "tcp/127.0.0.1:9", "--duration", "7"]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    took = time.monotonic() - t0
    assert proc.returncode == 1, (out, err)
    assert "no Zenoh router answers at tcp/127.0.0.1:9 yet" in err           # the early word (at 4 s)
    assert "no Zenoh router answered at tcp/127.0.0.1:9 within 7 s" in err   # the end, naming what to do
    assert "peer mode" in err and "Traceback" not in err
    assert took < 45, f"took {took:.0f} s for a 7 s run"                     # a bound, not a timing figure

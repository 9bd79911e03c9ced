"""`edge run` on a scan recording: the real laser pipeline, no MCU (parts found by the laser itself), results
on Zenoh with the right class against the renderer's ground truth, queryables answering."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import TOKEN, wait_for  # noqa: E402

from stripeline.proto.cli import main  # noqa: E402
from stripeline.edge.daemon.config import ConfigError, StationConfig  # noqa: E402
from stripeline.edge.daemon.station import Station  # noqa: E402
from stripeline.proto.session import close_session, open_session  # noqa: E402
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, paper_parts, write_scan  # noqa: E402


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("scan")
    truth = write_scan(out, paper_calibration(image_size=(376, 240), mm_per_px=0.42), paper_parts(extras=False),
                       BeltMotion(speed_mm_s=80, wobble=0.3))
    return out, truth


def write_config(tmp_path, scan_dir, port, **extra):
    text = f"""
station = "replay1"
calibration = "{scan_dir / 'calibration.json'}"
store = "{tmp_path / 'parts.sqlite'}"
[camera]
source = "recording"
path = "{scan_dir}"
pace = "fast"
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
token = "{TOKEN}"
"""
    path = tmp_path / "station.toml"
    path.write_text(text)
    path.chmod(0o600)       # it holds the token (daemon/secrets.py refuses it readable by others)
    return path


def test_replay_publishes_every_part_with_its_true_class(tmp_path, scan):
    scan_dir, truth = scan
    port = 17441
    config = StationConfig.load(write_config(tmp_path, scan_dir, port))
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    parts, maps = [], []
    sub = host.declare_subscriber("stripeline/replay1/part", lambda s: parts.append(json.loads(s.payload.to_string())))
    hsub = host.declare_subscriber("stripeline/replay1/heightmap", lambda s: maps.append(json.loads(s.attachment.to_string())))
    try:
        with Station(config) as station:
            assert station.daemon.finished.wait(120), "the replay did not finish"
            assert wait_for(lambda: len(parts) >= len(truth["parts"]) and station.store.pending_count() == 0, 20)
            cfg = json.loads(list(host.get("stripeline/replay1/config", timeout=3))[0].ok.payload.to_string())
            assert cfg["station"] == "replay1" and "token" not in cfg and TOKEN not in json.dumps(cfg)
            calib = json.loads(list(host.get("stripeline/replay1/calibration", timeout=3))[0].ok.payload.to_string())
            assert calib == json.loads((scan_dir / "calibration.json").read_text())
            counters = station.daemon.counters
        want = [p["class"] for p in truth["parts"]]
        assert [p["class"] for p in parts] == want
        assert [p["seq"] for p in parts] == list(range(1, len(want) + 1))
        for got, true in zip(parts, truth["parts"]):
            # the reject/centre count is where the footprint's centroid crosses the laser (truth counts from start)
            travelled = (got["centre_count"] - truth.get("start_count", 0)) * truth["mm_per_count"]
            assert abs(travelled - true["centroid_mm"][1]) < 1.0
            # coarse on purpose (half-size camera, 1 mm between profiles): the laser tests own accuracy
            assert abs(got["max_height_mm"] - true["max_height_mm"]) < 1.5
        assert [m["seq"] for m in maps] == [p["seq"] for p in parts]
        assert counters.dropped_capture == 0 and counters.dropped_processing == 0
        assert counters.frames_processed == counters.frames_captured
    finally:
        sub.undeclare()
        hsub.undeclare()
        close_session(host)


def test_edge_run_cli_replays_and_stops_by_itself(tmp_path, scan, capsys):
    scan_dir, truth = scan
    path = write_config(tmp_path, scan_dir, 17442)
    assert main(["edge", "run", "--config", str(path), "--duration", "120"]) == 0
    out = capsys.readouterr().out
    assert f"stopped after {len(truth['parts'])} parts" in out


def test_bad_station_config_names_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('station = "a/b"\n[zenoh]\ntoken = "0123456789"\n')
    with pytest.raises(Exception, match="station id"):
        StationConfig.load(bad)
    bad.write_text('station = "ok"\n[zenoh]\ntoken = "short"\n')
    with pytest.raises(ConfigError, match="zenoh.token"):
        StationConfig.load(bad)
    bad.write_text('station = "ok"\n[mcu]\nreject_offset = -5\n[zenoh]\ntoken = "0123456789abcdef"\n')
    bad.chmod(0o600)
    with pytest.raises(ConfigError, match="mcu.reject_offset"):
        StationConfig.load(bad)
    assert main(["edge", "run", "--config", str(tmp_path / "missing.toml")]) == 1


def test_live_station_without_mcu_url_says_so(tmp_path, scan):
    scan_dir, _ = scan
    config = StationConfig.from_dict({"station": "live1", "calibration": str(scan_dir / "calibration.json"),
                                      "store": str(tmp_path / "p.sqlite"), "camera": {"source": "device", "device": 0},
                                      "zenoh": {"token": TOKEN}})
    with pytest.raises(ConfigError, match="'mcu.url' is missing"):
        with Station(config):
            pass

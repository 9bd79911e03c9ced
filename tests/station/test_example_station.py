"""examples/: the runnable station (replay.toml: calibration, recipe, a short recording) runs with `stripeline
edge run` as it is, from a copy of the folder: its parts reach Zenoh with the recording's true classes, the
part its recipe fails says why, the store holds them, and a private token is made at the first run (none is
shipped). The live station's settings (station.toml) load as they are too."""

from __future__ import annotations

import json
import shutil
import stat
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from station_util import wait_for  # noqa: E402

from stripeline.edge.daemon.config import StationConfig  # noqa: E402
from stripeline.proto.cli import main  # noqa: E402
from stripeline.proto.payloads import parse_part  # noqa: E402
from stripeline.proto.session import close_session, open_session  # noqa: E402

EXAMPLES = Path(__file__).parents[2] / "examples"


@pytest.fixture()
def examples(tmp_path):
    copy = tmp_path / "examples"
    shutil.copytree(EXAMPLES, copy, ignore=shutil.ignore_patterns("token"))
    return copy


def test_the_example_station_runs_as_it_is(examples, capsys):
    assert not (examples / "token").exists()
    port = 17491
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    got = []
    sub = host.declare_subscriber("stripeline/example/part", lambda s: got.append(parse_part(s.payload.to_bytes())))
    try:
        code = main(["edge", "run", "--config", str(examples / "replay.toml"), "-l", f"tcp/127.0.0.1:{port}",
                     "--duration", "60"])
        assert code == 0
        assert wait_for(lambda: len(got) >= 3, timeout=10), got
    finally:
        sub.undeclare()
        close_session(host)
    out = capsys.readouterr().out
    assert "stopped after 3 parts, 214 frames" in out                # the recording's end stops it
    truth = json.loads((examples / "recording" / "truth.json").read_text())
    assert [p["class"] for p in got] == [t["class"] for t in truth["parts"]]
    failed = [p for p in got if p["decision"] == "fail"]
    assert [p["class"] for p in failed] == ["steep-slope"]              # recipe.toml: max_height_mm < 30
    assert failed[0]["failed_limits"][0]["limit"] == "max_height_mm" and failed[0]["failed_limits"][0]["max"] == 30.0
    token = examples / "token"
    assert stat.S_IMODE(token.stat().st_mode) == 0o600 and len(token.read_text().strip()) == 32
    assert main(["store", "summary", str(examples.parent / "var" / "example.sqlite"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["parts"] == 3 and summary["by_decision"] == {"pass": 2, "fail": 1}
    # a second run keeps the token it made; --json gives the run's summary
    first = token.read_text()
    assert main(["edge", "run", "--config", str(examples / "replay.toml"), "-l", f"tcp/127.0.0.1:{port}",
                 "--duration", "60", "--json"]) == 0
    assert token.read_text() == first
    again = json.loads(capsys.readouterr().out)
    assert again["station"] == "example" and again["parts"] == 3 and again["frames_captured"] == 214
    assert again["dropped_capture"] == again["dropped_processing"] == 0 and again["store"]["store_failures"] == 0


def test_the_live_station_settings_load_as_they_are(examples):
    config = StationConfig.load(examples / "station.toml")
    assert config.calibration.is_file() and config.recipe.is_file()
    assert config.mcu_url == "/dev/ttyUSB0" and config.camera["source"] == "device"
    assert len(config.token) == 32


def test_a_missing_calibration_names_the_setting_and_how_to_make_it(examples, capsys):
    (examples / "calibration.json").unlink()
    assert main(["edge", "run", "--config", str(examples / "replay.toml"), "-l", "tcp/127.0.0.1:17493",
                 "--duration", "5"]) == 1
    err = capsys.readouterr().err
    assert "replay.toml: 'calibration' names" in err and "stripeline calibrate camera" in err
    assert "--calib" not in err and "Traceback" not in err

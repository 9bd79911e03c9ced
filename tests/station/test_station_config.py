"""station.toml is checked strictly (issue 13): an unknown or misspelt key is refused with its file and line,
every value for its type, range and finiteness: a setting that does not take effect is a safety defect."""

import pytest

from stripeline.edge.daemon.config import ConfigError, StationConfig
from stripeline.edge.store import StoreLimits

TOKEN = "0123456789abcdef-token"

BASE = f"""station = "cfg1"
store = "parts.sqlite"

[mcu]
url = "/dev/ttyUSB0"
trigger_interval = 4
reject_offset = 2400
autostart = true

[processing]
queue_frames = 64

[zenoh]
token = "{TOKEN}"
"""


def load(tmp_path, text):
    path = tmp_path / "station.toml"
    path.write_text(text)
    path.chmod(0o600)           # it holds a token (daemon/secrets.py refuses a readable one)
    return StationConfig.load(path), path


def refused(tmp_path, text):
    with pytest.raises(ConfigError) as info:
        load(tmp_path, text)
    return str(info.value)


def test_the_example_shape_loads_with_its_values(tmp_path):
    cfg, _ = load(tmp_path, BASE)
    assert cfg.trigger_interval == 4 and cfg.reject_offset == 2400 and cfg.autostart is True
    assert cfg.store_limits == StoreLimits()


def test_a_string_for_a_flag_is_refused(tmp_path):
    msg = refused(tmp_path, BASE.replace("autostart = true", 'autostart = "false"'))
    assert "mcu.autostart" in msg and "true or false" in msg and "station.toml:8" in msg


def test_a_misspelt_key_is_refused_with_file_line_and_the_likely_key(tmp_path):
    msg = refused(tmp_path, BASE.replace("trigger_interval = 4", "trigger_intervall = 4"))
    assert "trigger_intervall" in msg and "station.toml:6" in msg and "trigger_interval" in msg.split("intervall")[1]
    msg = refused(tmp_path, BASE.replace('store = "parts.sqlite"', 'stor = "parts.sqlite"'))
    assert "'stor'" in msg and "station.toml:2" in msg
    msg = refused(tmp_path, BASE + "\n[procesing]\nqueue_frames = 3\n")
    assert "procesing" in msg and "station.toml:16" in msg


@pytest.mark.parametrize("line, key", [
    ("queue_frames = 64.5", "processing.queue_frames"),
    ("queue_frames = 0", "processing.queue_frames"),
    ("queue_frames = true", "processing.queue_frames"),
    ("queue_frames = 10000000000", "processing.queue_frames"),
    ("height_threshold_mm = nan", "processing.height_threshold_mm"),
    ("height_threshold_mm = inf", "processing.height_threshold_mm"),
    ("height_threshold_mm = -1.0", "processing.height_threshold_mm"),
    ("height_threshold_mm = \"0.5\"", "processing.height_threshold_mm"),
    ("nice = -21", "processing.nice"),
    ("nice = 20", "processing.nice"),
    ("nice = -5.0", "processing.nice"),
])
def test_processing_values_are_checked(tmp_path, line, key):
    msg = refused(tmp_path, BASE.replace("queue_frames = 64", line))
    assert key in msg and "station.toml:11" in msg


@pytest.mark.parametrize("old, new, key", [
    ("reject_offset = 2400", "reject_offset = -5", "mcu.reject_offset"),
    ("reject_offset = 2400", "reject_offset = 1e3", "mcu.reject_offset"),
    ("reject_offset = 2400", "heartbeat_s = nan", "mcu.heartbeat_s"),
    ("reject_offset = 2400", "heartbeat_s = 5.0", "mcu.heartbeat_s"),
    ("reject_offset = 2400", "duty = 300", "mcu.duty"),
    ("reject_offset = 2400", "auto_recover = 1", "mcu.auto_recover"),
    ('url = "/dev/ttyUSB0"', "url = 5", "mcu.url"),
    ("trigger_interval = 4", "trigger_interval = 0", "mcu.trigger_interval"),
    ('store = "parts.sqlite"', "store = 3", "store"),
])
def test_mcu_and_store_values_are_checked(tmp_path, old, new, key):
    msg = refused(tmp_path, BASE.replace(old, new))
    assert f"'{key}'" in msg


def test_store_retention_settings(tmp_path):
    text = BASE.replace('store = "parts.sqlite"\n', "") + (
        '\n[store]\npath = "p.sqlite"\nkeep_hours = 48\nmin_keep_hours = 12\nmax_mb = 500\n'
        'min_free_mb = 100\nhold_parts = 64\n')
    cfg, path = load(tmp_path, text)
    assert cfg.store == path.parent / "p.sqlite"
    assert cfg.store_limits == StoreLimits(keep_hours=48, min_keep_hours=12, max_mb=500, min_free_mb=100,
                                           hold_parts=64)
    assert "keep_hours" in refused(tmp_path, text.replace("keep_hours = 48", "keep_hours = 4"))   # < min_keep
    assert "store.max_mb" in refused(tmp_path, text.replace("max_mb = 500", "max_mb = -1"))
    assert "store.hold_parts" in refused(tmp_path, text.replace("hold_parts = 64", "hold_parts = 0"))
    assert "store.kep_hours" in refused(tmp_path, text.replace("keep_hours = 48", "kep_hours = 48"))


def test_zenoh_and_camera_values_are_checked(tmp_path):
    assert "zenoh.mode" in refused(tmp_path, BASE + 'mode = "server"\n')
    assert "zenoh.listen" in refused(tmp_path, BASE + 'listen = "tcp/127.0.0.1:7447"\n')
    assert "zenoh.listen[1]" in refused(tmp_path, BASE + 'listen = ["tcp/127.0.0.1:7447", 5]\n')
    cam = BASE + '\n[camera]\nsource = "device"\ndevice = 0\nexposure = 80\nhardware_triggered = true\n'
    cfg, _ = load(tmp_path, cam)
    assert cfg.camera["device"] == 0 and cfg.camera["hardware_triggered"] is True
    assert "camera.hardware_triggered" in refused(tmp_path, cam.replace("hardware_triggered = true",
                                                                          'hardware_triggered = "yes"'))
    assert "camera.exposure" in refused(tmp_path, cam.replace("exposure = 80", "exposure = inf"))
    assert "camera.laser_channel" in refused(tmp_path, cam + 'laser_channel = "infrared"\n')
    assert "camera.gian" in refused(tmp_path, cam + "gian = 4\n")
    assert "camera.pace" in refused(tmp_path, cam.replace('source = "device"', 'source = "recording"\npath = "r"\n'
                                                           'pace = "slow"'))


def test_a_table_where_a_value_belongs_and_back(tmp_path):
    assert "'mcu'" in refused(tmp_path, 'mcu = 5\n' + BASE.replace("[mcu]\n", "[mcu2]\n"))
    assert "'station'" in refused(tmp_path, BASE.replace('station = "cfg1"', "station = 1"))


def test_from_dict_is_as_strict_without_a_file():
    with pytest.raises(ConfigError, match="processing.queue_framez"):
        StationConfig.from_dict({"station": "x", "zenoh": {"token": TOKEN}, "processing": {"queue_framez": 3}})


def test_every_key_of_the_example_config_is_known():
    """examples/station.toml documents every setting: the strict check must take all of them."""
    import tomllib
    from pathlib import Path

    from stripeline.edge.daemon.config import SCHEMA, _Checker

    example = Path(__file__).parents[2] / "examples" / "station.toml"
    text = example.read_text()
    _Checker(str(example), text).keys(tomllib.loads(text), "", SCHEMA)

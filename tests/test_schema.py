"""Strict schemas: the station config and each set-up file kind (recipe, calibration, rig) refuse a quoted value
(a boolean or number in quotes), a misspelt key and a value of the wrong type, naming the file, the line and
the key; a good file still loads, and the physics checks still run after the schema."""

from __future__ import annotations

import json

import pytest

from stripeline.edge.calibration import Calibration
from stripeline.edge.daemon.config import ConfigError, StationConfig
from stripeline.edge.errors import CalibrationError, RecipeError
from stripeline.edge.oneshot.model import Rig, RigError, nominal_rig
from stripeline.edge.parts.recipe import Recipe
from stripeline.sim.laser_scene import paper_calibration

STATION = """\
station = "line1"
calibration = "calibration.json"

[mcu]
url = "/dev/ttyUSB0"
trigger_interval = 4
autostart = true

[zenoh]
token_file = "token"
"""


def line_of(text: str, needle: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), 1) if needle in line)


def at(path, text: str, needle: str) -> str:
    """`file:line` of the first line holding `needle`, as the message must start."""
    return f"{path}:{line_of(text, needle)}"


def refused(load, path, text, error, *words):
    path.write_text(text)
    with pytest.raises(error) as exc:
        load(path)
    message = str(exc.value)
    assert all(w in message for w in words), message
    assert "Traceback" not in message
    return message


# ---- station config ---------------------------------------------------------------------------------------

@pytest.fixture()
def station(tmp_path):
    token = tmp_path / "token"
    token.write_text("0123456789abcdef0123456789abcdef\n")
    token.chmod(0o600)
    path = tmp_path / "station.toml"
    path.write_text(STATION)
    assert StationConfig.load(path).autostart is True
    return path


def test_station_config_refuses_a_quoted_boolean_and_a_misspelt_key(station):
    text = STATION.replace("autostart = true", 'autostart = "false"')
    refused(StationConfig.load, station, text, ConfigError, at(station, text, 'autostart'),
            "'mcu.autostart'", "true or false", "'false'")
    text = STATION.replace("trigger_interval = 4", "trigger_intervall = 5")
    refused(StationConfig.load, station, text, ConfigError, at(station, text, 'trigger_intervall'),
            "unknown key 'mcu.trigger_intervall'", "did you mean 'mcu.trigger_interval'")
    text = STATION + '\n[alarms]\nbelt_speed_mm_s = "45"\n'
    refused(StationConfig.load, station, text, ConfigError, at(station, text, 'belt_speed_mm_s'),
            "'alarms.belt_speed_mm_s'", "must be a finite number")


# ---- recipe -----------------------------------------------------------------------------------------------

def test_recipe_refuses_a_quoted_number_a_misspelt_key_and_a_wrong_type(tmp_path):
    good = Recipe.default_path().read_text()
    path = tmp_path / "recipe.toml"
    path.write_text(good)
    assert Recipe.load(path).name == Recipe.default().name
    text = good.replace("top_range_mm = { max = 3.0 }", 'top_range_mm = { max = "3.0" }')
    refused(Recipe.load, path, text, RecipeError, at(path, text, '"3.0"'),
            "'class[0].top_range_mm.max' must be a number (without quotes)", '"3.0"')
    text = good.replace("gap_mm = 1.5", "gap_mn = 1.5")
    refused(Recipe.load, path, text, RecipeError, at(path, text, 'gap_mn'),
            "no setting 'gap_mn'", "did you mean 'gap_mm'")
    text = good.replace('class_head = "laser"', "class_head = true")
    refused(Recipe.load, path, text, RecipeError, at(path, text, 'class_head'),
            "'heads.class_head' must be one of", "got true")
    text = good + '\n[[class]]\nname = "tall"\n[class.limits]\nslope_deg = { max = "30" }\n'
    refused(Recipe.load, path, text, RecipeError, f"{path}:{len(text.splitlines())}", "'class[3].limits.slope_deg.max'")


def test_recipe_physics_checks_stay(tmp_path):
    path = tmp_path / "recipe.toml"
    refused(Recipe.load, path, '[[class]]\nname = "a"\nmax_height_mm = { min = 5, max = 2 }\n', RecipeError,
            "min 5.0 is not below max 2.0")


# ---- calibration ------------------------------------------------------------------------------------------

def test_calibration_refuses_a_quoted_number_a_misspelt_key_and_a_wrong_type(tmp_path):
    good = paper_calibration()
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(good, indent=2))
    Calibration.load(path)
    bad = json.loads(json.dumps(good))
    bad["belt_plane"]["d"] = str(bad["belt_plane"]["d"])
    text = json.dumps(bad, indent=2)
    refused(Calibration.load, path, text, CalibrationError, at(path, text, '"d": "'),
            "'belt_plane.d' must be a number (without quotes)")
    text = json.dumps({**good, "laser_plan": good["laser_plane"]}, indent=2)
    refused(Calibration.load, path, text, CalibrationError, at(path, text, 'laser_plan"'),
            "unknown key 'laser_plan'", "did you mean 'laser_plane'")
    text = json.dumps({**good, "distortion_model": False}, indent=2)
    refused(Calibration.load, path, text, CalibrationError, at(path, text, 'distortion_model'),
            "'distortion_model' must be one of", "got false")
    text = json.dumps({**good, "motion_per_count": [0.0, "0.1", 0.0]}, indent=2)
    refused(Calibration.load, path, text, CalibrationError, at(path, text, 'motion_per_count'),
            "'motion_per_count'[1] must be a number")


def test_calibration_physics_checks_stay(tmp_path):
    good = paper_calibration()
    path = tmp_path / "calibration.json"
    flipped = {**good, "belt_plane": {"normal": [-v for v in good["belt_plane"]["normal"]],
                                      "d": -good["belt_plane"]["d"]}}
    refused(Calibration.load, path, json.dumps(flipped), CalibrationError, "'belt_plane'", "above the belt")


# ---- one-shot rig -----------------------------------------------------------------------------------------

def test_rig_refuses_a_quoted_number_a_misspelt_key_and_a_wrong_type(tmp_path):
    good = nominal_rig().to_dict()
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(good, indent=2))
    assert Rig.load(path) == nominal_rig()
    bad = json.loads(json.dumps(good))
    bad["cam1"]["f"] = "16.252"                # float() took this before the schema
    text = json.dumps(bad, indent=2)
    refused(Rig.load, path, text, RigError, at(path, text, '"16.252"'),
            "'cam1.f' must be a number (without quotes)")
    bad = json.loads(json.dumps(good))
    bad["cam2"]["sensor"]["h_pixel"] = bad["cam2"]["sensor"].pop("h_pixels")
    text = json.dumps(bad, indent=2)
    refused(Rig.load, path, text, RigError, at(path, text, 'h_pixel"'),
            "unknown key 'cam2.sensor.h_pixel'", "did you mean 'h_pixels'")
    bad = json.loads(json.dumps(good))
    bad["projector"]["k1"] = True              # a boolean is not a number (float(True) was 1.0)
    text = json.dumps(bad, indent=2)
    refused(Rig.load, path, text, RigError, "'projector.k1' must be a number", "got true")

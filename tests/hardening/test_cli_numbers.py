"""Every number on the command line is checked for type, finiteness and range, with a message saying what to give."""

import argparse
import re
from pathlib import Path

import pytest

from stripeline.proto.argtypes import finite_float, int_range
from stripeline.proto.cli import main

REPO = Path(__file__).resolve().parents[2]


def test_finite_float_refuses_nan_inf_and_out_of_range():
    tilt = finite_float(0, 90, "deg", lo_open=True)
    assert tilt("75") == 75.0 and tilt("90") == 90.0
    for text, words in (("nan", "nan is not a finite number; give more than 0 and at most 90 deg"),
                        ("inf", "not a finite number"), ("-inf", "not a finite number"),
                        ("0", "0 is out of range"), ("91", "91 is out of range"), ("abc", "'abc' is not a number")):
        with pytest.raises(argparse.ArgumentTypeError, match=re.escape(words)):
            tilt(text)
    with pytest.raises(argparse.ArgumentTypeError, match=re.escape("give 0..90")):
        finite_float(0, 90)("1e400")


def test_int_range_refuses_fractions_and_out_of_range():
    duty = int_range(0, 255)
    assert duty("255") == 255 and duty(" 7 ") == 7
    for text in ("256", "-1", "1.5", "1e3", "nan", "9" * 5000):
        with pytest.raises(argparse.ArgumentTypeError, match="give 0..255"):
            duty(text)


@pytest.mark.parametrize("argv, option, words", [
    (["calibrate", "camera", "a.png", "--board", "chessboard:9x6:25", "--out", "c.json", "--max-tilt", "nan"],
     "--max-tilt", "nan is not a finite number"),
    (["calibrate", "motion", "a.png", "b.png", "--counts", "0", "1e30", "--board", "chessboard:9x6:25",
      "--camera", "c.json"], "--counts", "1e30 is out of range"),
    (["calibrate", "belt", "a.png", "--thickness", "-3", "--camera", "c.json"], "--thickness", "-3 is out of range"),
    (["calibrate", "laser-plane", "a.png", "--board", "chessboard:9x6:25", "--camera", "c.json", "--max-rms", "inf"],
     "--max-rms", "not a finite number"),
    (["mcu", "motor", "on", "--duty", "300"], "--duty", "give 0..255"),
    (["mcu", "trigger", "-5"], "n", "out of range"),
    (["train", "--synthetic", "10", "--out", "m.onnx", "--held-out", "1"], "--held-out", "1 is out of range"),
    (["edge", "run", "--config", "s.toml", "--duration", "-1"], "--duration", "out of range"),
    (["bench", "laser", "--frames", "x", "--seconds", "nan"], "--seconds", "not a finite number"),
    (["router", "--duration", "nan"], "--duration", "not a finite number"),
    (["host", "web", "--port", "70000"], "--port", "give 1..65535"),
    (["demo", "--speed", "1e9"], "--speed", "out of range"),
    (["demo", "--duration", "-5"], "--duration", "out of range"),
])
def test_cli_refuses_a_bad_number_naming_the_option(argv, option, words, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}" in err and words in err and "Traceback" not in err, err


# Options that still parse a bare float/int (sim/soak.py: being changed elsewhere; to be given ranges).
NOT_YET: set = set()   # every number option goes through stripeline.proto.argtypes
BARE = re.compile(r"add_argument\(\s*\"([\w-]+)\"[^)]*?type=(?:float|int)\b", re.S)


def test_no_cli_parses_a_bare_float_or_int():
    bare = set()
    for part in ("proto", "edge", "host", "sim"):
        for path in (REPO / part / "stripeline").rglob("*.py"):
            for option in BARE.findall(path.read_text()):
                bare.add((str(path.relative_to(REPO)), option))
    assert bare <= NOT_YET, f"number options without a range (use stripeline.proto.argtypes): {sorted(bare - NOT_YET)}"


def test_train_refuses_a_folder_as_out_and_a_file_as_recordings(tmp_path, capsys):
    (tmp_path / "m.onnx").mkdir()
    assert main(["train", "--synthetic", "60", "--out", str(tmp_path / "m.onnx"), "--quiet"]) == 1
    assert "is a folder" in capsys.readouterr().err
    (tmp_path / "rec").write_text("not a folder")
    assert main(["train", "--recordings", str(tmp_path / "rec"), "--out", str(tmp_path / "x.onnx"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "is a file, not a recording folder" in err and "Traceback" not in err, err
    assert main(["train", "--synthetic", "60", "--out", str(tmp_path / "y.onnx"), "--report", str(tmp_path),
                 "--quiet"]) == 1
    assert "is a folder" in capsys.readouterr().err

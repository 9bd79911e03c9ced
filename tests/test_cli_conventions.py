"""The command line's conventions (proto/cliconv.py), checked on every command's --help: one name per concept
(--calib, --duration, --out a folder for several files), --json on every command that prints a report, usage
errors exit 2, and the old spellings still work while hidden from --help."""

from __future__ import annotations

import argparse
import importlib

import pytest

from stripeline.proto.cli import command_table, main
from stripeline.proto.cliconv import RENAMED


def full_tree() -> dict[str, argparse.ArgumentParser]:
    """Every leaf command's parser by its words ("calibrate camera", "oneshot render", ...)."""
    root = argparse.ArgumentParser(prog="stripeline")
    sub = root.add_subparsers(dest="command")
    done = set()
    for _, (_, specs) in command_table().items():
        for spec in specs:
            if spec not in done:
                done.add(spec)
                module, _, function = spec.partition(":")
                getattr(importlib.import_module(module), function or "register")(sub)
    leaves = {}

    def walk(parser, words):
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            leaves[" ".join(words)] = parser
        for action in subs:
            for name, child in action.choices.items():
                walk(child, words + [name])

    walk(root, [])
    # `oneshot` parses its own rest: its steps, the stereo reconstruction and the one-camera one
    from stripeline.edge.oneshot import cli as oneshot

    steps = leaves.pop("oneshot").get_default("oneshot_steps")
    for name, (_, _, make) in steps.items():
        leaves[f"oneshot {name}"] = make()
    leaves["oneshot"] = oneshot._reconstruct_parser(steps)
    leaves["oneshot --procam"] = oneshot._single_parser()
    return leaves


TREE = full_tree()

# Commands that print no report (they stream events, serve, or write files and say where): no --json needed.
NOT_REPORTS = {
    "record": "writes a recording", "demo": "runs the demo", "router": "routes",
    "host web": "serves the dashboard", "mcu motor": "one action", "mcu trigger": "one action",
    "mcu capture": "one action", "mcu reject": "one action", "mcu clear": "one action",
    "mcu watch": "streams events", "mcu emulate": "runs the emulator", "store export": "writes a file",
    "oneshot rig": "writes a file", "oneshot pattern": "writes a file", "oneshot render-dots": "writes files",
    "oneshot render-colours": "writes files", "oneshot render": "writes files", "oneshot render-procam": "writes files",
}
# Commands that write several files: --out names the folder (an option, never a bare positional).
SEVERAL_FILES = ("replay", "record", "calibrate render", "oneshot render-dots", "oneshot render-colours",
                 "oneshot render")


def visible(parser) -> set[str]:
    return {s for a in parser._actions if a.help != argparse.SUPPRESS for s in a.option_strings}


def test_the_tree_is_complete():
    for words in ("calibrate camera", "calibrate laser-plane", "replay", "bench laser", "devices", "train",
                  "store list", "store summary", "mcu status", "host watch", "oneshot calibrate", "oneshot render"):
        assert words in TREE, sorted(TREE)


@pytest.mark.parametrize("words", sorted(TREE))
def test_help_shows_one_name_per_concept(words, capsys):
    parser = TREE[words]
    with pytest.raises(SystemExit) as done:
        parser.parse_args(["--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage:")
    flags = visible(parser)
    old = sorted(flags & set(RENAMED))
    assert not old, f"{words}: {old} shown; the name is {[RENAMED[o] for o in old]} (keep the old one hidden)"
    assert not flags & {"--seconds", "--time", "--calibration", "--output", "--output-dir"}, (words, flags)
    for o in old:
        assert RENAMED[o] in flags


@pytest.mark.parametrize("words", sorted(TREE))
def test_every_report_command_has_json(words):
    if words in NOT_REPORTS:
        return
    assert "--json" in visible(TREE[words]), f"{words} prints a report: give it --json (or list it in NOT_REPORTS)"


@pytest.mark.parametrize("words", SEVERAL_FILES)
def test_commands_writing_several_files_take_out_as_a_folder(words):
    parser = TREE[words]
    out = next(a for a in parser._actions if "--out" in a.option_strings)
    assert out.help != argparse.SUPPRESS
    assert not [a for a in parser._actions if not a.option_strings and a.help != argparse.SUPPRESS
                and a.dest in ("out", "out_dir", "output")]


@pytest.mark.parametrize("words", sorted(TREE))
def test_a_usage_error_exits_2(words, capsys):
    with pytest.raises(SystemExit) as done:
        TREE[words].parse_args(["--no-such-flag-at-all"])
    assert done.value.code == 2
    assert "usage:" in capsys.readouterr().err


@pytest.mark.parametrize("argv, dest, value", [
    (["calibrate", "belt", "a.png", "--laser", "--camera", "c.json"], "camera", "c.json"),
    (["calibrate", "belt", "a.png", "--laser", "--calib", "c.json"], "camera", "c.json"),
    (["bench", "laser", "--frames", "f", "--seconds", "3"], "seconds", 3.0),
    (["bench", "laser", "--frames", "f", "--duration", "3"], "seconds", 3.0),
    (["mcu", "watch", "--seconds", "4"], "seconds", 4.0),
    (["mcu", "watch", "--duration", "4"], "seconds", 4.0),
    (["mcu", "emulate", "--seconds", "5"], "seconds", 5.0),
])
def test_old_spellings_still_work(argv, dest, value):
    from stripeline.proto.cli import build_parser

    args = build_parser(argv).parse_args(argv)
    assert getattr(args, dest) == value


def test_oneshot_rig_is_still_accepted_as_calib():
    steps = TREE["oneshot calibrate"]
    assert steps.parse_args(["m.json", "--rig", "r.json", "--out", "o.json"]).rig == "r.json"
    assert steps.parse_args(["m.json", "--calib", "r.json", "--out", "o.json"]).rig == "r.json"


def test_a_missing_required_renamed_flag_names_the_new_one(capsys):
    with pytest.raises(SystemExit) as done:
        main(["calibrate", "belt", "a.png", "--laser"])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert "--calib" in err and "--camera" not in err


# ---- the new --json reports say what their text says ------------------------------------------------------

def test_replay_json_summary_matches_scan_json(tmp_path, capsys):
    import json

    from stripeline.sim.laser_scene import BeltMotion, paper_calibration, paper_parts, write_scan

    rec = tmp_path / "rec"
    truth = write_scan(rec, paper_calibration(image_size=(376, 240), mm_per_px=0.42), paper_parts(extras=False),
                       BeltMotion(speed_mm_s=80, wobble=0.3))
    assert main(["replay", str(rec), "--out", str(tmp_path / "out"), "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    scan = json.loads((tmp_path / "out" / "scan.json").read_text())
    assert summary["parts"] == len(scan["parts"]) == len(truth["parts"])
    assert summary["passed"] + summary["failed"] == summary["parts"]
    assert summary["passed"] == sum(p["decision"] == "pass" for p in scan["parts"])
    assert summary["classes"] == {c: sum(p["class"] == c for p in scan["parts"]) for c in summary["classes"]}
    assert summary["frames"] == scan["frames"]


def test_devices_json(capsys):
    import json

    assert main(["devices", "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert set(found) == {"cameras", "serial_ports", "usb_adapters", "note"}
    assert all("device" in p and "looks_like_mcu" in p for p in found["serial_ports"])


def test_host_watch_json_lines():
    import io
    import json

    from stripeline.host.watch import watch

    part = {"seq": 3, "class": "flat", "decision": "pass", "max_height_mm": float("nan")}

    class Listeners(list):          # a part arrives as soon as watch listens
        def append(self, fn):
            super().append(fn)
            fn({"type": "alive", "station": "s1", "online": True})
            fn({"type": "part", "station": "s1", "part": part})

    class Model:
        listeners = Listeners()
        stations = {"s1": object()}
        refused = {}
        last_refusal = None

    out = io.StringIO()
    assert watch(Model(), 0.5, out, status_every=10.0, as_json=True) == 0
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    assert lines[0] == {"type": "alive", "station": "s1", "online": True}
    assert lines[1]["type"] == "part" and lines[1]["part"]["seq"] == 3
    assert lines[1]["part"]["max_height_mm"] is None            # strict JSON: NaN is null


# ---- progress: a bar on a terminal, plain lines otherwise, nothing with --quiet ------------------------------

def test_progress_plain_lines_on_a_pipe_and_a_bar_on_a_terminal():
    import io

    from stripeline.edge.progress import Progress

    pipe = io.StringIO()
    with Progress("render", total=3, stream=pipe, every_s=0.0, tty=False) as p:
        p.start("cam1")
        p.step("cam1.png")
        p.step("cam2.png")
        p.step("done")
    lines = pipe.getvalue().splitlines()
    assert lines[0].startswith("render: 0/3") and lines[0].endswith("cam1...")
    assert [line.split(" (")[0] for line in lines[1:]] == ["render: 1/3", "render: 2/3", "render: 3/3"]
    slow = io.StringIO()
    with Progress("train", total=100, stream=slow, every_s=3600.0, tty=False) as p:
        for _ in range(100):
            p.step()
    assert len(slow.getvalue().splitlines()) == 2               # the first and the last, not 100
    term = io.StringIO()
    with Progress("render", total=2, stream=term, tty=True) as p:
        p.step("a")
        p.step("b")
    assert "\r" in term.getvalue() and "2/2" in term.getvalue()   # tqdm's bar, redrawn in place
    quiet = io.StringIO()
    with Progress("render", total=2, stream=quiet, enabled=False, tty=True) as p:
        p.step()
    assert quiet.getvalue() == ""


def test_render_dots_shows_progress_and_quiet_silences_it(tmp_path, capsys):
    assert main(["oneshot", "rig", "--out", str(tmp_path / "rig.json"), "--size", "128x96"]) == 0
    capsys.readouterr()
    assert main(["oneshot", "render-dots", "--calib", str(tmp_path / "rig.json"), "--out", str(tmp_path / "d"),
                 "--heights", "0,10"]) == 0
    err = capsys.readouterr().err
    assert "oneshot render-dots: 4/4" in err and "cam2_z01.png" in err
    assert main(["oneshot", "render-dots", "--calib", str(tmp_path / "rig.json"), "--out", str(tmp_path / "q"),
                 "--heights", "0", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


@pytest.mark.hil
def test_mcu_hello_and_status_json_over_the_emulated_mcu(capsys):
    import json
    import shutil

    if shutil.which("s51") is None:
        pytest.skip("s51 not installed (make setup installs sdcc-ucsim)")
    from stripeline.proto.uart.constants import fault_names
    from stripeline.sim.hil import EmulatedMcu

    with EmulatedMcu() as mcu:
        assert main(["mcu", "-e", mcu.url, "hello", "--json"]) == 0
        hello = json.loads(capsys.readouterr().out)
        assert main(["mcu", "-e", mcu.url, "status", "--json"]) == 0
        status = json.loads(capsys.readouterr().out)
    assert hello["fw_version"] and hello["proto_version"] >= 1
    assert {"count", "uptime_ms", "faults", "motor_on", "crc_errors"} <= set(status)
    assert status["fault_names"] == fault_names(status["faults"])


def test_calibrate_steps_show_a_bar_on_a_terminal_and_lines_otherwise(monkeypatch):
    import io
    import sys
    from types import SimpleNamespace

    from stripeline.edge.calib.report import step_progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    for stream, bar in ((io.StringIO(), False), (Terminal(), True)):
        monkeypatch.setattr(sys, "stderr", stream)
        say = step_progress(SimpleNamespace(quiet=False, step="camera"))
        say("detecting chessboard in v0.png (1/2)")
        say("detecting chessboard in v1.png (2/2)")
        text = stream.getvalue()
        assert "v1.png (2/2)" in text and ("\r" in text) == bar, text
    assert step_progress(SimpleNamespace(quiet=True, step="camera")) is None

"""The `stripeline` command tree: built from the parts' manifests without importing their areas, one word
shared by two parts (the simulators' steps join the edge's words), usage errors and plain error lines."""

import json
import subprocess
import sys

import pytest

from stripeline.edge.commands import COMMANDS as EDGE_COMMANDS
from stripeline.host.commands import COMMANDS as HOST_COMMANDS
from stripeline.proto.cli import build_parser, command_table, main
from stripeline.sim.commands import COMMANDS as SIM_COMMANDS

PROBE = """
import json, sys
from stripeline.proto.cli import build_parser
build_parser({argv!r})
areas = sorted(m for m in sys.modules if m.startswith(("stripeline.edge.", "stripeline.host.", "stripeline.sim."))
               and not m.endswith(".commands"))
heavy = sorted(m for m in ("numpy", "cv2", "scipy", "onnxruntime", "onnx", "zenoh", "serial") if m in sys.modules)
print(json.dumps({{"areas": areas, "heavy": heavy}}))
"""


def imported_by(argv: list[str]) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE.format(argv=argv)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_top_level_help_imports_no_area():
    seen = imported_by([])
    assert seen == {"areas": [], "heavy": []}, seen


def test_a_command_imports_only_its_own_area():
    seen = imported_by(["host", "--help"])
    assert seen["areas"] and all(m.startswith("stripeline.host.") for m in seen["areas"]), seen
    assert not {"numpy", "cv2", "scipy", "onnxruntime"} & set(seen["heavy"]), seen
    seen = imported_by(["replay", "--help"])
    assert not any(m.startswith(("stripeline.host.", "stripeline.sim.")) for m in seen["areas"]), seen


def test_every_installed_part_contributes_its_words():
    table = command_table()
    for manifest in (EDGE_COMMANDS, HOST_COMMANDS, SIM_COMMANDS):
        assert set(manifest) <= set(table)
    # a shared word keeps the summary of the part that owns it and the modules of both
    summary, modules = table["calibrate"]
    assert summary == EDGE_COMMANDS["calibrate"][0]
    assert modules == list(EDGE_COMMANDS["calibrate"][1]) + list(SIM_COMMANDS["calibrate"][1])


@pytest.mark.parametrize("word, leaf", [("calibrate", "render"), ("mcu", "emulate"), ("calibrate", "check"),
                                        ("mcu", "status")])
def test_shared_words_carry_both_parts_leaves(word, leaf, capsys):
    with pytest.raises(SystemExit) as done:
        build_parser([word, "--help"]).parse_args([word, "--help"])
    assert done.value.code == 0
    assert leaf in capsys.readouterr().out


def test_oneshot_lists_the_simulators_steps_in_chain_order(capsys):
    with pytest.raises(SystemExit):
        main(["oneshot", "--help"])
    text = capsys.readouterr().out
    chain = [line.split()[0] for line in text.splitlines() if line.startswith("  ") and not line.startswith("   ")]
    assert chain[:8] == ["rig", "render-dots", "calibrate", "render-colours", "colours", "pattern", "render",
                         "CAM1"], chain


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as done:
        main(["no-such-command"])
    assert done.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_a_station_error_is_one_line_without_traceback(tmp_path, capsys):
    assert main(["calibrate", "check", str(tmp_path / "missing.json")]) != 0
    err = capsys.readouterr()
    assert "Traceback" not in err.err + err.out

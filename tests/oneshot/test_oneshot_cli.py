"""The `stripeline oneshot` commands, chained as a user would run them, and their error messages."""

import json

import numpy as np
import pytest

from stripeline.proto.cli import main
from stripeline.edge.oneshot.ply import read_ply


def _run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_chain_from_rig_to_point_cloud(tmp_path, capsys):
    d = str(tmp_path)
    assert _run(capsys, "oneshot", "rig", "--out", f"{d}/rig.json")[0] == 0
    assert _run(capsys, "oneshot", "render-colours", "--rig", f"{d}/rig.json", "--out", f"{d}/trials",
                "--levels", "4")[0] == 0
    code, out, _ = _run(capsys, "oneshot", "colours", f"{d}/trials", "--out", f"{d}/colours.json",
                        "--count", "6", "--json")
    assert code == 0 and len(json.loads(out)["selected"]) == 6
    assert _run(capsys, "oneshot", "pattern", "--colours", f"{d}/colours.json", "--out", f"{d}/pattern.json",
                "--image", f"{d}/pattern.png")[0] == 0
    assert _run(capsys, "oneshot", "render", "--rig", f"{d}/rig.json", "--pattern", f"{d}/pattern.json",
                "--out", f"{d}/scene", "--size", "512x384")[0] == 0
    code, out, _ = _run(capsys, "oneshot", f"{d}/scene/cam1.png", f"{d}/scene/cam2.png", "--calib",
                        f"{d}/rig.json", "--pattern", f"{d}/pattern.json", "--out", f"{d}/cloud.ply", "--json")
    assert code == 0
    rep = json.loads(out)
    for key in ("points", "stripes_seen", "stripes_matched", "conflicts_removed", "time_s"):
        assert key in rep
    assert rep["stripes_matched"] > 0.9 * rep["stripes_seen"]
    ply = read_ply(f"{d}/cloud.ply")
    assert len(ply) == rep["points"] > 10000
    # The points lie on the demo scene: floor at z = 0, objects up to 120 mm.
    z = ply["z"]
    assert np.percentile(z, 1) > -2 and z.max() < 125
    # The same pattern given as the image of what was projected decodes the same.
    code, out, _ = _run(capsys, "oneshot", f"{d}/scene/cam1.png", f"{d}/scene/cam2.png", "--calib",
                        f"{d}/rig.json", "--pattern", f"{d}/pattern.png", "--colours", f"{d}/colours.json",
                        "--out", f"{d}/cloud2.ply", "--json")
    assert code == 0 and json.loads(out)["points"] == rep["points"]


def test_calibrate_command(tmp_path, capsys):
    d = str(tmp_path)
    main(["oneshot", "rig", "--out", f"{d}/rig.json", "--size", "512x384"])
    assert _run(capsys, "oneshot", "render-dots", "--rig", f"{d}/rig.json", "--out", f"{d}/dots",
                "--heights", "0:60:20")[0] == 0
    code, out, _ = _run(capsys, "oneshot", "calibrate", f"{d}/dots/manifest.json", "--rig", f"{d}/rig.json",
                        "--out", f"{d}/cal.json", "--json")
    rep = json.loads(out)
    assert code == 0 and rep["dots"] == 4 * 81 and rep["E1_mean_mm"] < 0.2 and len(rep["parameters"]) == 27


def test_errors_are_one_line_messages(tmp_path, capsys):
    code, _, err = _run(capsys, "oneshot", "a.png", "b.png", "--calib", str(tmp_path / "none.json"),
                        "--pattern", "p.json", "--out", "c.ply")
    assert code == 1 and "rig file not found" in err and "Traceback" not in err
    (tmp_path / "rig.json").write_text("{}")
    code, _, err = _run(capsys, "oneshot", "calibrate", str(tmp_path / "m.json"), "--rig",
                        str(tmp_path / "rig.json"), "--out", "x.json")
    assert code == 1 and "missing 'projector'" in err
    with pytest.raises(SystemExit):
        main(["oneshot", "pattern", "--kind", "zigzag"])

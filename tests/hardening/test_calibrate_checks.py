"""`stripeline calibrate` reports a wrong chessboard size (more or fewer inner corners than --board says) and
an outlier view (per-view RMS at least 3x the other views' median), on rendered views with known truth."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from stripeline.edge.calib.board import Board
from stripeline.edge.calib.camera import calibrate_camera, outlier_views
from stripeline.edge.calib.detect import BoardSizeError, check_board_size, detect, to_grey
from stripeline.proto.cli import main
from stripeline.sim.calib_render import CalibRenderer, camera_poses, station_camera

BOARD = "chessboard:9x6:25"


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    board = Board.parse(BOARD)
    camera = station_camera()
    renderer = CalibRenderer(camera, board)
    rng = np.random.default_rng(4)
    rendered = [renderer.render(r, t, rng=rng) for r, t in camera_poses(board, camera, count=6, seed=5)]
    folder = tmp_path_factory.mktemp("views")
    paths = []
    for i, v in enumerate(rendered):
        paths.append(folder / f"v{i}.png")
        cv2.imwrite(str(paths[-1]), v.image)
    return board, rendered, paths


@pytest.mark.parametrize("spec, right", [("chessboard:8x6:25", "9x6"), ("chessboard:10x7:25", "9x6"),
                                         ("chessboard:5x9:25", "6x9")])   # (said in the spec's orientation)
def test_a_wrong_board_size_is_named_with_the_right_one(views, tmp_path, capsys, spec, right):
    _, _, paths = views
    code = main(["calibrate", "camera", *map(str, paths[:4]), "--board", spec, "--out", str(tmp_path / "c.json"),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "wrong board size" in err and f"{right} inner corners" in err
    assert f"--board chessboard:{right}:25" in err and "Traceback" not in err
    assert not (tmp_path / "c.json").exists()


def test_a_spec_smaller_than_the_board_found_is_refused(views):
    _, rendered, _ = views
    grey = to_grey(rendered[1].image)
    check_board_size(grey, Board.parse(BOARD), "v1")                    # the right spec: nothing to say
    check_board_size(grey, Board.parse("chessboard:6x9:25"), "v1")      # the same board turned: fine
    with pytest.raises(BoardSizeError, match="has 9x6 inner corners, more than the 8x5"):
        check_board_size(grey, Board.parse("chessboard:8x5:25"), "v1")


def test_the_right_size_calibrates_and_an_outlier_view_is_reported(views, tmp_path, capsys):
    board, rendered, paths = views
    dets = [detect(v.image, board, f"v{i}") for i, v in enumerate(rendered)]
    assert all(d.ok for d in dets)
    clean = calibrate_camera(dets)
    assert clean.outliers == []
    rng = np.random.default_rng(1)
    dets[3].image_points = dets[3].image_points + rng.normal(0, 1.5, dets[3].image_points.shape)  # a moved board
    result = calibrate_camera(dets)
    rms = {v["name"]: v["rms_px"] for v in result.per_view}
    others = np.median([r for n, r in rms.items() if n != "v3"])
    assert rms["v3"] >= 3 * others                                       # the oracle: the RMS the fit reports
    assert [o["name"] for o in result.outliers] == ["v3"]
    assert result.outliers[0]["times_median"] == pytest.approx(rms["v3"] / others, rel=0.01)
    assert result.report()["outlier_views"] == result.outliers
    # the command's text report says it in words, its --json has the list
    code = main(["calibrate", "camera", *map(str, paths), "--board", BOARD, "--out", str(tmp_path / "c.json"), "--json",
                 "--quiet"])
    assert code == 0
    assert json.loads(capsys.readouterr().out)["outlier_views"] == []


def test_outlier_rule_is_three_times_the_median_of_the_others():
    views = [{"name": f"v{i}", "rms_px": r} for i, r in enumerate([0.1, 0.12, 0.11, 0.29, 0.36])]
    assert [o["name"] for o in outlier_views(views)] == ["v4"]           # 0.36 >= 3 x 0.115; 0.29 < 3 x 0.115
    assert outlier_views(views[:2]) == []                                 # too few views to tell

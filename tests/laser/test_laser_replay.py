"""`stripeline replay` end to end on a short rendered recording: outputs, their formats, and clear errors."""

import json
import shutil

import cv2
import numpy as np
import pytest

from stripeline.proto.cli import main
from stripeline.edge.laser.export import mesh_volume, read_stl
from stripeline.edge.oneshot.ply import read_ply
from stripeline.edge.errors import RecordingError
from stripeline.edge.replay import replay
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_scene import START_COUNT, BeltMotion, paper_calibration, write_scan


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "scan"
    parts = [PartSpec("cylinder", x_mm=3.0, y_mm=25.0, radius_mm=12.0, height_mm=16.0, slope_deg=20.0, slope_dir_deg=0.0)]
    # a fast belt keeps the recording short (about 80 frames); its frames are 0.7 mm apart at most, so the
    # top slopes across the belt, where the pixel pitch (not the frame spacing) resolves the rim
    truth = write_scan(root, paper_calibration(), parts, BeltMotion(speed_mm_s=45.0, wobble=0.3, seed=5), length_mm=45.0)
    return root, truth


def test_replay_writes_every_output(recording, tmp_path, capsys):
    root, truth = recording
    out = tmp_path / "out"
    assert main(["replay", str(root), "--out", str(out)]) == 0
    scan = json.loads((out / "scan.json").read_text())
    assert scan["frames"] == truth["frames"] and scan["profiles"] == scan["frames"]
    assert set(scan["velocity"]) == {"mean_mm_s", "min_mm_s", "max_mm_s", "consistent"}
    assert 40 < scan["velocity"]["mean_mm_s"] < 50 and scan["velocity"]["consistent"] is False  # +-30 % wobble
    [part] = scan["parts"]
    assert set(part) == {"id", "class", "decision", "max_height_mm", "mean_height_mm", "top_range_mm", "slope_deg",
                         "volume_mm3", "footprint_mm2", "centroid_mm", "encoder_span", "probability", "model_id",
                         "top_model", "max_height_sd_mm", "top_range_sd_mm", "top_rms_mm", "failed_limits",
                         "flank_area_mm2", "flank_volume_mm3", "flank_area_sd_mm2"}
    # the reasons of the decision: each broken limit with its value and bounds (none for a passing part)
    assert isinstance(part["failed_limits"], list) and all("limit" in f for f in part["failed_limits"])
    assert part["decision"] != "pass" or part["failed_limits"] == []
    t = truth["parts"][0]
    # a tilted cylinder's top is a plane: measured on the fitted plane, with its uncertainties
    assert part["top_model"] == "plane" and 0 < part["max_height_sd_mm"] < 0.1 and 0 < part["top_range_sd_mm"] < 0.1
    assert abs(part["top_range_mm"] - t["top_range_mm"]) <= 0.3
    assert part["class"] == t["class"] == "low-slope" and part["decision"] == "pass"
    assert abs(part["max_height_mm"] - t["max_height_mm"]) <= 0.1
    assert abs(part["volume_mm3"] / t["volume_mm3"] - 1) <= 0.02
    first, last = part["encoder_span"]
    assert START_COUNT < first < last

    z = cv2.imread(str(out / "heightmap.tiff"), cv2.IMREAD_UNCHANGED)
    meta = json.loads((out / "heightmap.json").read_text())
    assert z.dtype == np.float32 and list(z.shape) == meta["shape"] and np.isnan(z).any()
    assert abs(np.nanmax(z) - t["max_height_mm"]) < 0.3
    picture = cv2.imread(str(out / "heightmap.png"), cv2.IMREAD_COLOR)
    assert picture is not None and picture.shape[0] > z.shape[0] and picture.shape[1] >= z.shape[1]
    assert (picture == 255).all(axis=2).sum() > 100  # the part's outline and label are drawn in white
    points = read_ply(out / "cloud.ply")
    assert len(points) == scan["points"] and abs(points["z"].max() - t["max_height_mm"]) < 0.3
    triangles, normals = read_stl(out / f"part-{part['id']}.stl")
    # closed and outward: the mesh volume is the part's (the mesh runs through cell centres: a little less)
    assert 0.95 < mesh_volume(triangles) / t["volume_mm3"] < 1.01


def test_frame_errors_name_file_and_row(recording, tmp_path):
    root, _ = recording
    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    (broken / "frames" / "000005.png").write_bytes(b"not a png")
    with pytest.raises(RecordingError, match=r"000005\.png.*row 7.*not a readable PNG"):
        replay(broken, tmp_path / "o1", progress=False)
    (broken / "frames" / "000005.png").unlink()
    with pytest.raises(RecordingError, match=r"000005\.png.*row 7.*missing"):
        replay(broken, tmp_path / "o2", progress=False)


def test_csv_errors_name_the_row(recording, tmp_path, capsys):
    root, _ = recording
    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    rows = (broken / "frames.csv").read_text().splitlines()
    rows[3] = rows[3].rsplit(",", 1)[0] + ",10"  # encoder jumps back
    (broken / "frames.csv").write_text("\n".join(rows) + "\n")
    assert main(["replay", str(broken), "--out", str(tmp_path / "o")]) == 1
    assert "row 4" in capsys.readouterr().err
    rows[3] = "3,abc,1000"
    (broken / "frames.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(RecordingError, match="row 4.*whole numbers"):
        replay(broken, tmp_path / "o", progress=False)


def test_frames_not_matching_the_calibration_are_refused(recording, tmp_path):
    root, _ = recording
    broken = tmp_path / "small"
    shutil.copytree(root, broken)
    calib = json.loads((broken / "calibration.json").read_text())
    calib["image_size"] = [640, 480]
    calib["camera_matrix"][0][2] = 320.0
    (broken / "calibration.json").write_text(json.dumps(calib))
    with pytest.raises(RecordingError, match="752x480.*640x480"):
        replay(broken, tmp_path / "o", progress=False)


def test_bench_laser_json(recording, capsys):
    root, _ = recording
    assert main(["bench", "laser", "--frames", str(root), "--json", "--seconds", "0.2", "--max-frames", "16"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frame_shape"] == [480, 752] and result["profiles_per_s"] > 0
    # the plain numpy CoG baseline, timed in the same run, and the ratio to it (a figure, not asserted)
    assert result["numpy_cog_profiles_per_s"] > 0
    assert result["ratio_to_numpy_cog"] == pytest.approx(result["profiles_per_s"] / result["numpy_cog_profiles_per_s"])
    # the pipeline's search (ROI) is the figure, the full search beside it
    assert result["search"] == "roi" and result["full_search"]["profiles_per_s"] > 0
    assert result["full_search"]["ratio_to_numpy_cog"] == pytest.approx(
        result["full_search"]["profiles_per_s"] / result["numpy_cog_profiles_per_s"])


@pytest.mark.parametrize("layout", ["16-bit", "colour"])
def test_16_bit_and_colour_frames_give_the_same_part(recording, tmp_path, layout):
    root, truth = recording
    other = tmp_path / layout
    shutil.copytree(root, other)
    for path in sorted((other / "frames").glob("*.png")):
        grey = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if layout == "16-bit":
            image = grey.astype(np.uint16) * 257
        else:  # the laser in the red channel, some room light in the others
            image = np.dstack([np.full_like(grey, 40), np.full_like(grey, 60), grey])
        cv2.imwrite(str(path), image)
    scan = replay(other, tmp_path / "out", progress=False)
    [part] = scan["parts"]
    t = truth["parts"][0]
    assert part["class"] == t["class"]
    assert abs(part["max_height_mm"] - t["max_height_mm"]) <= 0.1
    assert abs(part["volume_mm3"] / t["volume_mm3"] - 1) <= 0.02


def test_missing_calibration_is_named_and_calib_overrides(recording, tmp_path, capsys):
    root, truth = recording
    bare = tmp_path / "bare"
    shutil.copytree(root, bare)
    (bare / "calibration.json").rename(tmp_path / "elsewhere.json")
    assert main(["replay", str(bare), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    assert "calibration.json: calibration file not found" in capsys.readouterr().err
    assert main(["replay", str(bare), "--out", str(tmp_path / "o"), "--quiet", "--calib", str(tmp_path / "elsewhere.json")]) == 0
    assert json.loads((tmp_path / "o" / "scan.json").read_text())["parts"][0]["class"] == truth["parts"][0]["class"]

"""The shipped model on envelope scenes it never saw (issue 17): sizes and heights across the station's range,
planar tops named like the class definition, domes and spheres unknown, the daemon's records; bad model
files refused at start-up.

Parts come from the independent envelope generator (stripeline.sim.envelope), scanned by the pipeline as
replay does: held-out scenes of set A (never trained on) and two scenes built here for what the issue
names (a 46 mm tall flat cylinder, a dome, a hemisphere, a short low-slope box).
"""

import json

import cv2
import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.proto.cli import main
from stripeline.edge.daemon.pipeline import LaserPipeline
from stripeline.edge.learn import DEFAULT_MODEL, LEARNED_RECIPE
from stripeline.edge.learn.classifier import ModelClassifier, build_classifier
from stripeline.edge.learn.onnx_classifier import ModelError
from stripeline.edge.parts.recipe import Recipe
from stripeline.sim.envelope import EnvelopePart, render_scan
from stripeline.sim.laser_scene import paper_calibration
from stripeline.sim.training_parts import custom_scene, held_out_seed, scan_custom, scene_rows

HELD_OUT_SCENES = 12  # about two dozen parts of set A (cached after the first run, keyed on the pipeline source)


@pytest.fixture(scope="module")
def model():
    cv2.setNumThreads(1)
    return ModelClassifier(DEFAULT_MODEL)


@pytest.fixture(scope="module")
def held_out(model):
    return [row for i in range(HELD_OUT_SCENES) for row in scene_rows(held_out_seed("A", i), model)]


def _chosen_scene():
    parts = [
        EnvelopePart("cylinder", x_mm=-24.0, y_mm=36.0, radius_mm=15.0, height_mm=46.0),  # taller than most training parts
        EnvelopePart("dome", x_mm=24.0, y_mm=36.0, radius_mm=16.0, height_mm=12.0, cap_mm=5.0),
        EnvelopePart("cap", x_mm=-20.0, y_mm=110.0, radius_mm=14.0, height_mm=14.0),  # a hemisphere: a sphere's top
        EnvelopePart("box", x_mm=22.0, y_mm=110.0, width_mm=30.0, length_mm=20.0, angle_deg=20.0, height_mm=9.0,
                     tilt_deg=12.0, azimuth_deg=0.0),  # top range ~7 mm: low-slope
    ]
    return custom_scene(held_out_seed("B", 999), parts, speed_mm_s=40.0)


@pytest.fixture(scope="module")
def chosen_scan():
    return render_scan(_chosen_scene())


@pytest.fixture(scope="module")
def chosen(model, chosen_scan):
    found = scan_custom(chosen_scan.scene, chosen_scan)
    return {(p.truth["kind"] if p.truth else None): (p, model.predict_part(p.record, p.patch, p.pitch_mm)) for p in found}


def test_tall_flat_cylinder_is_flat_not_unknown(chosen):
    part, prediction = chosen["cylinder"]
    assert part.truth["class"] == "flat"
    assert prediction.class_name == "flat", prediction
    assert prediction.probability > 0.9


def test_dome_and_hemisphere_are_unknown_and_the_box_is_named(chosen):
    for kind in ("dome", "cap"):
        _, prediction = chosen[kind]
        assert prediction.class_name == "unknown", (kind, prediction)
        assert "plane_share" in prediction.reason
    part, prediction = chosen["box"]
    assert prediction.class_name == part.truth["class"] == "low-slope"


def test_held_out_parts_far_from_a_border_are_named_right(held_out):
    """Set A's first scenes: every matte planar part >= 0.5 mm from a border right, no such part unknown,
    every dome and cap unknown. (Shiny parts whose mirror ghost lies over the top are a known limit: the
    bench reports them.)"""
    found = [r for r in held_out if r.found]
    assert len(found) >= 20
    planar = [r for r in found if r.planar and not r.shiny]
    assert planar
    wrong = [(r.source, r.truth_class, r.model_class) for r in planar if r.border_mm >= 0.5 and not r.model_right]
    assert not wrong
    assert not [r.source for r in planar if r.model_class == "unknown"]
    curved = [r for r in found if not r.planar]
    assert all(r.model_class == "unknown" for r in curved), [(r.source, r.model_class) for r in curved]


def test_near_a_border_the_model_is_unsure_and_far_from_it_sure(held_out):
    planar = [r for r in held_out if r.found and r.planar and not r.shiny]
    far = [r.probability for r in planar if r.border_mm >= 2.0]
    assert far and min(far) > 0.9
    near = [r.probability for r in planar if r.border_mm < 0.5]
    if near:  # the truth itself is a coin toss within the station's resolution
        assert min(near) < max(far)


def test_daemon_says_model_and_probability_per_part(chosen_scan):
    scan = chosen_scan
    calibration = Calibration.from_dict(json.loads(json.dumps(scan.calibration)))
    pipeline = LaserPipeline(calibration, LEARNED_RECIPE)
    for frame, (_, encoder) in zip(scan.frames, scan.records):
        pipeline.add_frame(frame, encoder)
    records = [r for r, _, _ in pipeline.cut(scan.records[0][1], scan.records[-1][1])]
    assert len(records) == 4
    assert {r["model_id"] for r in records} == {ModelClassifier(DEFAULT_MODEL).model_id}
    assert all(0 <= r["probability"] <= 1 for r in records)
    assert sorted(r["class"] for r in records).count("unknown") == 2


def _recipe_with_model(tmp_path, model_bytes: bytes):
    (tmp_path / "model.onnx").write_bytes(model_bytes)
    text = LEARNED_RECIPE.read_text().replace('classifier = "default_model.onnx"', 'classifier = "model.onnx"')
    (tmp_path / "recipe.toml").write_text(text)
    return tmp_path / "recipe.toml"


def test_corrupt_model_fails_when_the_station_starts(tmp_path):
    recipe = _recipe_with_model(tmp_path, DEFAULT_MODEL.read_bytes()[:300])
    with pytest.raises(ModelError, match="model.onnx: not a valid ONNX model"):
        build_classifier(Recipe.load(recipe))
    with pytest.raises(ModelError, match="not a valid ONNX model"):
        LaserPipeline(Calibration.from_dict(paper_calibration()), recipe)


def test_replay_refuses_a_bad_model_before_reading_frames(tmp_path, capsys):
    recipe = _recipe_with_model(tmp_path, b"not an onnx file")
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "calibration.json").write_text(json.dumps(paper_calibration()))
    (rec / "frames.csv").write_text("index,t_us,encoder\n0,0,1000\n")  # its frame is missing on purpose
    assert main(["replay", str(rec), "--out", str(tmp_path / "out"), "--recipe", str(recipe)]) == 1
    err = capsys.readouterr().err
    assert "model.onnx: not a valid ONNX model" in err


def test_learned_recipe_is_the_default_recipe_with_the_model():
    """learned_recipe.toml repeats the default recipe's classes, limits and segmentation: they must not drift apart."""
    learned, default = Recipe.load(LEARNED_RECIPE), Recipe.default()
    assert (learned.classifier, default.classifier) == ("default_model.onnx", "rules")
    assert learned.classes == default.classes
    assert learned.limits == default.limits and learned.segmentation == default.segmentation


def test_model_for_other_classes_than_the_recipe_is_refused(tmp_path):
    recipe = _recipe_with_model(tmp_path, DEFAULT_MODEL.read_bytes())
    recipe.write_text(recipe.read_text().replace('name = "steep-slope"', 'name = "tall"'))
    with pytest.raises(ModelError, match=r"model classes .*'steep-slope'.* not all in the recipe's classes"):
        build_classifier(Recipe.load(recipe))

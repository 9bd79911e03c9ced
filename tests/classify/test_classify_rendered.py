"""The shipped model on rendered scans it never saw: unseen sizes, noise and belt wobble; domes are unknown.

One scan is rendered for the module and fed to the daemon's LaserPipeline (recipe with the learned
classifier, so build_classifier runs the ONNX model); the same height map is then inspected with the
learned recipe's classifier (the replay path) and with the rules, so both are scored on exactly the same parts.
"""

import json

import cv2
import numpy as np
import pytest

from stripeline.edge.calibration import Calibration
from stripeline.proto.cli import main
from stripeline.edge.daemon.pipeline import LaserPipeline
from stripeline.edge.learn import DEFAULT_MODEL, LEARNED_RECIPE
from stripeline.edge.learn.classifier import build_classifier
from stripeline.edge.learn.onnx_classifier import ModelError
from stripeline.edge.parts.classifier import RulesClassifier
from stripeline.edge.parts.inspect import inspect_heightmap
from stripeline.edge.parts.recipe import Recipe
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_render import RenderOptions
from stripeline.sim.laser_scene import START_COUNT, BeltMotion, paper_calibration, scan_frames
from stripeline.sim.training_parts import UNSEEN_SIZES, lay_out, random_part

CLASSES = ("flat", "low-slope", "steep-slope")
# Noisier than the renderer's defaults, with the full +-30 % wobble the issue asks for.
NOISY = RenderOptions(noise_dn=2.2, speckle=0.3, ambient_dn=12.0)
WOBBLE = BeltMotion(speed_mm_s=38.0, wobble=0.3, period_s=1.3, seed=11)


def _truth_at(truths, offset_mm, centroid):
    distance = [np.hypot(t["centroid_mm"][0] - centroid[0], t["centroid_mm"][1] + offset_mm - centroid[1]) for t in truths]
    assert min(distance) < 10, f"part at {centroid} matches no rendered part"
    return truths[int(np.argmin(distance))]


@pytest.fixture(scope="module")
def scanned():
    cv2.setNumThreads(1)
    rng = np.random.default_rng(2024)
    parts = [random_part(rng, CLASSES[i % 3], UNSEEN_SIZES) for i in range(9)]
    parts.insert(4, PartSpec("dome", 0.0, 0.0, 10.0, radius_mm=16.5))  # a shape the model never saw
    parts = lay_out(parts, rng)
    calibration = paper_calibration()
    pipeline = LaserPipeline(Calibration.from_dict(calibration), LEARNED_RECIPE)
    first = last = None
    for _, encoder, frame, _ in scan_frames(calibration, parts, WOBBLE, options=NOISY, seed=5):
        pipeline.add_frame(frame, encoder)
        first = encoder if first is None else first
        last = encoder
    heightmap = pipeline.builder.heightmap()
    spans = pipeline.builder.profile_spans()
    learned_recipe = Recipe.load(LEARNED_RECIPE)
    learned = inspect_heightmap(heightmap, learned_recipe, build_classifier(learned_recipe), profiles=spans)
    rules = inspect_heightmap(heightmap, Recipe.default(), RulesClassifier(Recipe.default()), profiles=spans)
    daemon = pipeline.cut(first, last)
    offset = START_COUNT * Calibration.from_dict(calibration).mm_per_count  # the map's y includes the counts before the scan
    truths = [p.truth() for p in parts]
    return {"truth": [_truth_at(truths, offset, p.record["centroid_mm"]) for p in learned],
            "learned": [p.record for p in learned], "rules": [p.record for p in rules],
            "daemon": [r for r, _, _ in daemon]}


def test_every_rendered_part_is_found(scanned):
    assert len(scanned["learned"]) == 10
    assert len(scanned["rules"]) == 10
    assert sorted(t["spec"]["radius_mm"] for t in scanned["truth"] if t["spec"]["kind"] == "dome") == [16.5]


def test_model_beats_98_percent_and_the_rules_on_unseen_sizes(scanned):
    known = [i for i, t in enumerate(scanned["truth"]) if t["spec"]["kind"] != "dome"]
    truth = [scanned["truth"][i]["class"] for i in known]
    model = [scanned["learned"][i]["class"] for i in known]
    rules = [scanned["rules"][i]["class"] for i in known]
    model_acc = np.mean([a == b for a, b in zip(model, truth)])
    rules_acc = np.mean([a == b for a, b in zip(rules, truth)])
    assert model_acc >= 0.98, list(zip(truth, model))
    assert model_acc >= rules_acc
    for i in known:
        record = scanned["learned"][i]
        assert record["model_id"].startswith("default_model-")
        assert 0.8 <= record["probability"] <= 1.0
        assert record["decision"] == "pass"


def test_dome_is_unknown_and_fails(scanned):
    (i,) = [i for i, t in enumerate(scanned["truth"]) if t["spec"]["kind"] == "dome"]
    assert scanned["learned"][i]["class"] == "unknown"
    assert scanned["learned"][i]["decision"] == "fail"
    # The rules cannot tell: the dome's spread of heights puts it in a class.
    assert scanned["rules"][i]["class"] != "unknown"


def test_daemon_classifies_with_the_model(scanned):
    by_place = {tuple(np.round(r["centroid_mm"], 3)): r for r in scanned["learned"]}
    assert len(scanned["daemon"]) == 10
    for record in scanned["daemon"]:
        same = by_place[tuple(np.round(record["centroid_mm"], 3))]
        assert record["class"] == same["class"]
        assert record["model_id"] == same["model_id"]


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

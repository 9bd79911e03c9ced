"""`stripeline train` on a recording (truth.json or labels.csv, reproducible, bad labels refused); the
same recording replayed with the learned recipe."""

import json
import shutil
from dataclasses import replace

import cv2
import numpy as np
import pytest

from stripeline.proto.cli import main
from stripeline.edge.learn import DEFAULT_MODEL, LEARNED_RECIPE
from stripeline.edge.learn.onnx_classifier import OnnxClassifier
from stripeline.sim.laser_parts import PartSpec
from stripeline.sim.laser_scene import BeltMotion, paper_calibration, write_scan

CLASSES = ("flat", "low-slope", "steep-slope")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    cv2.setNumThreads(1)
    # Two parts of each class, their true top ranges well inside it (flat 0 and 1.4 mm, low-slope ~8 and
    # ~9 mm, steep ~20 and ~22 mm), one after another along the belt.
    parts, y = [], 30.0
    for spec in (PartSpec("cylinder", -4.0, 0.0, 17.0, radius_mm=16.0),
                 PartSpec("cylinder", 5.0, 0.0, 23.5, radius_mm=12.5, slope_deg=17.7, slope_dir_deg=40.0),
                 PartSpec("box", 0.0, 0.0, 23.5, width_mm=32.0, length_mm=24.0, slope_deg=34.5),
                 PartSpec("box", 3.0, 0.0, 17.0, width_mm=40.0, length_mm=24.0, slope_deg=2.0),
                 PartSpec("box", -3.0, 0.0, 23.5, width_mm=24.0, length_mm=40.0, slope_deg=12.7, slope_dir_deg=90.0),
                 PartSpec("cylinder", 0.0, 0.0, 23.5, radius_mm=20.5, slope_deg=26.0, slope_dir_deg=200.0)):
        _, _, y0, y1 = spec.bounds()
        parts.append(replace(spec, y_mm=y + (y1 - y0) / 2))
        y += (y1 - y0) + 20.0
    root = tmp_path_factory.mktemp("train") / "rec"
    truth = write_scan(root, paper_calibration(), parts, BeltMotion(speed_mm_s=45.0, wobble=0.2, seed=8), seed=8)
    return root, truth


def _copy_with_labels(recording, tmp_path, labels_text):
    """A second view of the recording (frames shared) with a labels.csv beside it."""
    root = tmp_path / "labelled"
    root.mkdir()
    (root / "frames").symlink_to(recording / "frames")
    for name in ("frames.csv", "calibration.json", "recording.json"):
        shutil.copy(recording / name, root / name)
    (root / "labels.csv").write_text(labels_text)
    return root


def test_train_from_truth_is_reproducible_and_reports(recording, tmp_path, capsys):
    root, truth = recording
    args = ["train", "--recordings", str(root), "--seed", "3", "--held-out", "0.5", "--quiet"]
    assert main(args + ["--out", str(tmp_path / "a.onnx"), "--report", str(tmp_path / "a.json")]) == 0
    out = capsys.readouterr().out
    assert "model: held-out accuracy" in out and "rules: held-out accuracy" in out
    assert main(args + ["--out", str(tmp_path / "b.onnx")]) == 0
    assert (tmp_path / "a.onnx").read_bytes() == (tmp_path / "b.onnx").read_bytes()
    report = json.loads((tmp_path / "a.json").read_text())
    assert report["train_parts"] == 3 and report["held_out_parts"] == 3
    for who in ("model", "rules"):
        matrix = np.array(report[who]["confusion"])
        assert matrix.shape == (3, 4)
        assert matrix.sum(axis=1).tolist() == [1, 1, 1]  # one held-out part of each true class
        assert report[who]["accuracy"] == pytest.approx(np.trace(matrix[:, :3]) / 3)
    assert report["onnx_disagreements"] == 0
    runner = OnnxClassifier(tmp_path / "a.onnx")
    assert runner.classes == list(CLASSES) and runner.model_id == report["model_id"]
    assert sorted(p["class"] for p in truth["parts"]) == sorted(CLASSES * 2)


def test_labels_file_overrides_truth_and_is_checked(recording, tmp_path, capsys):
    root, _ = recording
    labelled = _copy_with_labels(root, tmp_path, "id,class\n1,flat\n2,round\n")
    assert main(["train", "--recordings", str(labelled), "--out", str(tmp_path / "m.onnx"), "--quiet"]) == 1
    assert "labels.csv: labels ['round'] are not classes of the recipe" in capsys.readouterr().err
    (labelled / "labels.csv").write_text("id,class\n1,flat\nsix,flat\n")
    assert main(["train", "--recordings", str(labelled), "--out", str(tmp_path / "m.onnx"), "--quiet"]) == 1
    assert "labels.csv: row 3: part id must be a whole number" in capsys.readouterr().err
    (labelled / "labels.csv").write_text("id,class\n1,flat\n2,flat\n3,low-slope\n")
    assert main(["train", "--recordings", str(labelled), "--out", str(tmp_path / "m.onnx"), "--quiet"]) == 1
    assert "['low-slope', 'steep-slope'] have fewer than 2 labelled parts" in capsys.readouterr().err
    assert not (tmp_path / "m.onnx").exists()


def test_train_options_are_checked(tmp_path, capsys):
    assert main(["train", "--synthetic", "5", "--out", str(tmp_path / "m.onnx")]) == 1
    assert "render at least 18 parts" in capsys.readouterr().err
    assert main(["train", "--synthetic", "30", "--out", str(tmp_path / "m.bin")]) == 1
    assert "name the model file *.onnx" in capsys.readouterr().err


def test_synthetic_without_the_simulators_says_what_to_install(tmp_path, capsys, monkeypatch):
    from stripeline.edge.learn import cli as learn_cli

    monkeypatch.setattr(learn_cli, "entry_points", lambda **selection: [])  # no package declares a parts source
    assert main(["train", "--synthetic", "120", "--out", str(tmp_path / "m.onnx")]) == 1
    assert "--synthetic renders parts: install the simulators (pip install ./sim)" in capsys.readouterr().err
    assert not (tmp_path / "m.onnx").exists()


def test_replay_runs_the_learned_recipe(recording, tmp_path):
    root, truth = recording
    assert main(["replay", str(root), "--out", str(tmp_path / "out"), "--recipe", str(LEARNED_RECIPE)]) == 0
    scan = json.loads((tmp_path / "out" / "scan.json").read_text())
    # truth.json lists parts in the order they reach the laser, as scan.json does
    assert [p["class"] for p in scan["parts"]] == [p["class"] for p in truth["parts"]]
    assert {p["decision"] for p in scan["parts"]} == {"pass"}
    assert {p["model_id"] for p in scan["parts"]} == {OnnxClassifier(DEFAULT_MODEL).model_id}
    assert all(0.8 <= p["probability"] <= 1 for p in scan["parts"])


def test_shipped_model_is_what_its_training_command_writes(tmp_path):
    """The shipped file, refitted from the parts cache its training command wrote beside it (no rendering:
    the cache holds the reconstructed parts' features), comes out byte for byte; the cache is the one the
    provenance names."""
    import hashlib

    import onnxruntime as ort

    from stripeline.edge.learn import DEFAULT_PARTS, export
    from stripeline.edge.learn.training import fit, read_cache

    meta = ort.InferenceSession(str(DEFAULT_MODEL), providers=["CPUExecutionProvider"]).get_modelmeta().custom_metadata_map
    provenance = json.loads(meta["provenance"])
    key, parts = read_cache(DEFAULT_PARTS)
    assert key["seed"] == provenance["seed"] and key["synthetic"] == provenance["synthetic"] == len(parts)
    assert key["pipeline"] == provenance["pipeline"] and key["generator"] == "stripeline.sim.envelope.random_scene"
    assert provenance["class_borders"] == [3.0, 15.0]  # the default recipe's, as the command passes them
    model, _ = fit(parts, list(CLASSES), seed=provenance["seed"], held_out=provenance["held_out"], provenance=provenance,
                   borders=provenance["class_borders"])
    export.save(model, tmp_path / "again.onnx")
    assert hashlib.sha256((tmp_path / "again.onnx").read_bytes()).hexdigest() == hashlib.sha256(DEFAULT_MODEL.read_bytes()).hexdigest()


def test_parts_cache_of_other_features_is_not_reused(tmp_path, monkeypatch):
    """A parts cache holds feature vectors: written under another features' format (contract.FORMAT), it is
    not reused for the same key (the vectors would be computed by other code), and it is for the same format."""
    from stripeline.edge.learn import training
    from stripeline.edge.learn.contract import FEATURE_NAMES

    parts = [training.LabelledPart(np.arange(len(FEATURE_NAMES), dtype=np.float32), "flat", "part 1", "flat")]
    key = {"seed": 7, "recipe": "r", "synthetic": 1}
    training.save_cache(tmp_path / "p.npz", key, parts)
    again = training.load_cache(tmp_path / "p.npz", key)
    assert again is not None and np.array_equal(again[0].features, parts[0].features)
    monkeypatch.setattr(training, "FORMAT", "stripeline-part-classifier/4")
    assert training.load_cache(tmp_path / "p.npz", key) is None

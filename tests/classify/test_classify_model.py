"""The model file contract: export checked by onnx, runner agrees with NumPy, bad files fail at start-up."""

import json

import numpy as np
import onnx
import pytest

from stripeline.edge.learn import export
from stripeline.edge.learn.contract import FEATURE_NAMES, INPUT, OUTPUT_NOVELTY, OUTPUT_PROBABILITIES
from stripeline.edge.learn.model import confusion_matrix, train
from stripeline.edge.learn.onnx_classifier import ModelError, OnnxClassifier

CLASSES = ["flat", "low-slope", "steep-slope"]


def _toy_features(rng, n_per_class=30):
    """Feature vectors whose class is set by top_range/slope, with sizes spread like real parts."""
    rows, labels = [], []
    for label, (top_range, slope) in enumerate([(0.3, 0.2), (8.0, 12.0), (25.0, 35.0)]):
        for _ in range(n_per_class):
            d = rng.uniform(25, 50)
            h = rng.uniform(15, 30)
            tr = top_range * d / 37 + rng.normal(0, 0.1)
            area = np.pi * d * d / 4
            rows.append([h + tr / 2, h, tr, slope + rng.normal(0, 0.5), area * h, area, tr * 1.15,
                         h / (h + tr / 2), rng.uniform(0.03, 0.08), rng.uniform(0.77, 0.80), rng.uniform(1.0, 1.05),
                         rng.uniform(0.0, 0.05), rng.uniform(0.96, 0.99), rng.uniform(0.85, 1.0), tr + rng.normal(0, 0.05)])
            labels.append(label)
    return np.asarray(rows), np.asarray(labels)


@pytest.fixture(scope="module")
def toy_model():
    x, y = _toy_features(np.random.default_rng(1))
    return train(x, y, CLASSES, provenance={"seed": 1}), x, y


@pytest.fixture()
def model_file(toy_model, tmp_path):
    return export.save(toy_model[0], tmp_path / "toy.onnx")


def test_exported_graph_passes_checker_and_matches_numpy(toy_model, model_file):
    model, x, y = toy_model
    onnx.checker.check_model(onnx.load(str(model_file)), full_check=True)
    runner = OnnxClassifier(model_file)
    rng = np.random.default_rng(2)
    probe = x + rng.normal(0, 0.05, x.shape) * x.std(axis=0)
    prob_np, novelty_np = model.predict(probe)
    prob_rt, novelty_rt = runner._session.run([OUTPUT_PROBABILITIES, OUTPUT_NOVELTY], {INPUT: probe.astype(np.float32)})
    np.testing.assert_allclose(prob_rt, prob_np, atol=1e-4)
    np.testing.assert_allclose(novelty_rt, novelty_np, rtol=1e-3, atol=1e-3)
    predictions = runner.predict(x)
    assert [p.class_name for p in predictions] == [CLASSES[i] for i in y]


def test_part_outside_envelope_is_unknown_with_reason(model_file, toy_model):
    _, x, y = toy_model
    runner = OnnxClassifier(model_file)
    odd = x[0].copy()
    odd[FEATURE_NAMES.index("plane_share")] = 0.15  # a curved top: no plane holds more than a band of it
    prediction = runner.predict(odd)[0]
    assert prediction.class_name == "unknown"
    assert prediction.nearest_class == "flat"
    assert "plane_share" in prediction.reason
    odd[FEATURE_NAMES.index("plane_share")] = 0.5  # a planar top with a mirror ghost over half of it: planar
    assert runner.predict(odd)[0].class_name == "flat"
    # From the flattest low-slope part down to the steepest flat one: the answer goes from one class to
    # the other (a class is a range: a part near a border is one or the other, never unknown), and the
    # probability drops towards one half at the border.
    walk = np.repeat(x[y == 1][np.argmin(x[y == 1, 2])][None], 200, axis=0)
    top = np.linspace(x[y == 1, 2].min(), x[y == 0, 2].max(), 200)
    walk[:, FEATURE_NAMES.index("top_range_mm")] = top
    walk[:, FEATURE_NAMES.index("plane_range_mm")] = top * 1.15
    walk[:, FEATURE_NAMES.index("on_plane_range_mm")] = top
    walk[:, FEATURE_NAMES.index("fill_ratio")] = walk[:, 1] / (walk[:, 1] + top / 2)
    predictions = runner.predict(walk)
    said = [p.class_name for p in predictions]
    changes = [said[0]] + [b for a, b in zip(said, said[1:]) if b != a]
    assert changes == ["low-slope", "flat"]
    at_border = said.index("flat")
    assert predictions[at_border].probability < 0.8
    assert predictions[0].probability > 0.95 and predictions[-1].probability > 0.95


def test_model_id_follows_file_content(toy_model, tmp_path):
    model, _, _ = toy_model
    a = OnnxClassifier(export.save(model, tmp_path / "a.onnx"))
    model.provenance = {"seed": 99}
    b = OnnxClassifier(export.save(model, tmp_path / "a2.onnx"))
    assert a.model_id.startswith("a-") and b.model_id.startswith("a2-")
    assert a.model_id.split("-")[-1] != b.model_id.split("-")[-1]


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        OnnxClassifier(tmp_path / "none.onnx")


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_corrupt_file_fails_at_start_up(model_file, damage):
    data = model_file.read_bytes()
    model_file.write_bytes({"truncate": data[: len(data) // 2], "garbage": b"\x08\x07not a model" * 50,
                            "empty": b""}[damage])
    with pytest.raises(ModelError, match="not a valid ONNX model|not a stripeline part classifier"):
        OnnxClassifier(model_file)


def _rewrite(model_file, **props):
    proto = onnx.load(str(model_file))
    meta = {p.key: p.value for p in proto.metadata_props}
    meta.update(props)
    del proto.metadata_props[:]
    onnx.helper.set_model_props(proto, meta)
    model_file.write_bytes(proto.SerializeToString())


def test_model_for_other_features_is_refused(model_file):
    _rewrite(model_file, features=json.dumps(list(FEATURE_NAMES[:-1]) + ["hue"]))
    with pytest.raises(ModelError, match=r"other features.*missing \['on_plane_range_mm'\].*unknown \['hue'\]"):
        OnnxClassifier(model_file)


def test_model_of_an_older_feature_contract_is_refused_with_retrain(model_file):
    """Format 4's features were computed on every top cell, format 5's on a sub-grid (issue 16): same names,
    other values, so a file of the older contract is refused and the message says to retrain."""
    _rewrite(model_file, **{"stripeline.format": "stripeline-part-classifier/4"})
    with pytest.raises(ModelError, match=r"another feature contract.*'stripeline-part-classifier/4'.*retrain it with `stripeline train`"):
        OnnxClassifier(model_file)


def test_foreign_onnx_model_is_refused(tmp_path):
    graph = onnx.helper.make_graph(
        [onnx.helper.make_node("Relu", ["x"], ["y"])], "other",
        [onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1, 3])],
        [onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, 3])])
    proto = onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 17)])
    proto.ir_version = 10
    path = tmp_path / "relu.onnx"
    path.write_bytes(proto.SerializeToString())
    with pytest.raises(ModelError, match="not a stripeline part classifier"):
        OnnxClassifier(path)


def test_class_count_mismatch_is_refused(model_file):
    _rewrite(model_file, classes=json.dumps(CLASSES + ["dome"]))
    with pytest.raises(ModelError, match="envelope tensors|expected"):
        OnnxClassifier(model_file)


def test_confusion_matrix_counts_unknown_column():
    m = confusion_matrix(np.array([0, 0, 1, 2]), np.array([0, -1, 2, 2]), 3)
    assert m.tolist() == [[1, 0, 0, 1], [0, 0, 1, 0], [0, 0, 1, 0]]


def test_size_never_makes_a_part_unknown(model_file, toy_model):
    """The class definition ignores size and height: ten times taller, larger parts are named as before."""
    _, x, y = toy_model
    runner = OnnxClassifier(model_file)
    big = x.copy()
    for name in ("max_height_mm", "mean_height_mm", "volume_mm3", "footprint_mm2"):
        big[:, FEATURE_NAMES.index(name)] *= 10
    assert [p.class_name for p in runner.predict(big)] == [CLASSES[i] for i in y]


def test_borders_from_the_recipe_stay_where_the_definition_puts_them():
    """With the recipe's borders the softmax changes class at 3 and 15 mm of the class feature even when the
    training parts leave wide gaps there (an unconstrained fit would put its border anywhere in the gap),
    and the sharpness is learned: sure far from a border, about one half at it."""
    rng = np.random.default_rng(3)
    x, y = _toy_features(rng)
    j = FEATURE_NAMES.index("on_plane_range_mm")
    model = train(x, y, CLASSES, borders=[3.0, 15.0])
    assert model.provenance["class_borders"] == [3.0, 15.0]
    probe = np.repeat(x[:1], 4, axis=0)
    probe[:, j] = [2.95, 3.05, 14.95, 15.05]
    assert [CLASSES[i] for i in model.predicted_classes(probe)] == ["flat", "low-slope", "low-slope", "steep-slope"]
    prob, _ = model.predict(probe)
    assert 0.35 < prob[0].max() < 0.65 and 0.35 < prob[3].max() < 0.65
    far = probe.copy()
    far[:, j] = [0.5, 9.0, 9.0, 30.0]
    assert model.predict(far)[0].max(axis=1).min() > 0.95
    with pytest.raises(ValueError, match="increasing"):
        train(x, y, CLASSES, borders=[15.0, 3.0])

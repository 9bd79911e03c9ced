"""Part model files from anywhere: checked before onnxruntime loads them; hostile graphs refused quickly, clearly.

The hostile models are built with the `onnx` package (the test suite has it; the station's runner does not
import it). A Loop of 10^12 iterations would hang onnxruntime: it must be refused without being run, so
those cases load in a child process that the test kills if it hangs, and the message must say why.
"""

import json
import subprocess
import sys

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from stripeline.edge.learn import DEFAULT_MODEL
from stripeline.edge.learn import contract
from stripeline.edge.learn.contract import FEATURE_NAMES
from stripeline.edge.learn.model_check import check_model_bytes
from stripeline.edge.learn.onnx_classifier import ModelError, OnnxClassifier

META = {p.key: p.value for p in onnx.load(str(DEFAULT_MODEL)).metadata_props}
F = len(FEATURE_NAMES)


def shipped() -> onnx.ModelProto:
    return onnx.load(str(DEFAULT_MODEL))


def save(tmp_path, proto: onnx.ModelProto, name="m.onnx", meta=None):
    """The model with the shipped metadata, its format and features those of the contract as it stands (so a
    contract change does not hide what each case checks behind a format refusal)."""
    del proto.metadata_props[:]
    current = {"stripeline.format": contract.FORMAT, "features": json.dumps(list(FEATURE_NAMES))}
    helper.set_model_props(proto, META | current | (meta or {}))
    path = tmp_path / name
    path.write_bytes(proto.SerializeToString())
    return path


def loop_model(trips: int = 10**12) -> onnx.ModelProto:
    """The contract's input and outputs, but the probabilities come out of a Loop of `trips` iterations."""
    body = helper.make_graph(
        [helper.make_node("Identity", ["v_in"], ["v_out"]), helper.make_node("Identity", ["cond_in"], ["cond_out"])],
        "body",
        [helper.make_tensor_value_info("i", TensorProto.INT64, []),
         helper.make_tensor_value_info("cond_in", TensorProto.BOOL, []),
         helper.make_tensor_value_info("v_in", TensorProto.FLOAT, ["N", 3])],
        [helper.make_tensor_value_info("cond_out", TensorProto.BOOL, []),
         helper.make_tensor_value_info("v_out", TensorProto.FLOAT, ["N", 3])])
    inits = [numpy_helper.from_array(np.array(trips, np.int64), "trips"),
             numpy_helper.from_array(np.array(True), "cond"),
             numpy_helper.from_array(np.array([0, 1, 2], np.int64), "idx"),
             numpy_helper.from_array(np.array([1], np.int64), "axis1")]
    nodes = [helper.make_node("Gather", ["features", "idx"], ["start"], axis=1),
             helper.make_node("Loop", ["trips", "cond", "start"], ["probabilities"], body=body),
             helper.make_node("Identity", ["probabilities"], ["novelty"]),
             helper.make_node("Unsqueeze", ["features", "axis1"], ["x3"]),
             helper.make_node("Sub", ["x3", "x3"], ["excursion"])]
    graph = helper.make_graph(
        nodes, "hostile", [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["N", F])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["N", 3]),
         helper.make_tensor_value_info("novelty", TensorProto.FLOAT, ["N", 3]),
         helper.make_tensor_value_info("excursion", TensorProto.FLOAT, ["N", 3, F])], initializer=inits)
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    proto.ir_version = 10
    return proto


LOAD = "from stripeline.edge.learn.onnx_classifier import OnnxClassifier, ModelError\n" \
       "try:\n    OnnxClassifier({path!r})\n    print('LOADED')\nexcept ModelError as exc:\n    print('REFUSED', exc)\n"


def load_in_child(path) -> str:
    """Load in a child process: a hang is a failure (killed after a minute), not a stuck test suite."""
    try:
        out = subprocess.run([sys.executable, "-c", LOAD.format(path=str(path))], capture_output=True, text=True,
                             timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{path}: loading hung (a hostile graph reached onnxruntime)")
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    return out.stdout.strip()


def test_a_loop_of_10_12_iterations_is_refused_unrun(tmp_path):
    answer = load_in_child(save(tmp_path, loop_model()))
    assert answer.startswith("REFUSED") and "Loop node with a subgraph" in answer and "m.onnx" in answer, answer


def test_a_loop_without_the_contract_is_refused_too(tmp_path):
    path = tmp_path / "bare.onnx"
    path.write_bytes(loop_model().SerializeToString())
    answer = load_in_child(path)
    assert answer.startswith("REFUSED") and "not a stripeline part classifier" in answer, answer


@pytest.mark.parametrize("op, extra", [("If", {}), ("Scan", {}), ("Relu", {}), ("ConstantOfShape", {}),
                                       ("Expand", {}), ("Tile", {})])
def test_ops_outside_the_exporters_set_are_refused(tmp_path, op, extra):
    proto = shipped()
    proto.graph.node.append(helper.make_node(op, ["probabilities"], ["spare"], **extra))
    with pytest.raises(ModelError, match=f"{op} node"):
        OnnxClassifier(save(tmp_path, proto))


def test_a_custom_domain_op_is_refused(tmp_path):
    proto = shipped()
    proto.graph.node.append(helper.make_node("Add", ["probabilities", "probabilities"], ["spare"], domain="com.evil"))
    with pytest.raises(ModelError, match="com.evil.Add node"):
        OnnxClassifier(save(tmp_path, proto))


def test_too_many_nodes_are_refused(tmp_path):
    proto = shipped()
    for i in range(100):
        proto.graph.node.append(helper.make_node("Add", ["probabilities", "probabilities"], [f"spare{i}"]))
    with pytest.raises(ModelError, match="more than 64 nodes"):
        OnnxClassifier(save(tmp_path, proto))


def test_a_huge_or_external_initializer_is_refused(tmp_path):
    proto = shipped()
    proto.graph.initializer.append(numpy_helper.from_array(np.zeros((1, 100000), np.float32), "big"))
    with pytest.raises(ModelError, match="initializer 'big'"):
        OnnxClassifier(save(tmp_path, proto))
    proto = shipped()
    tensor = proto.graph.initializer[1]
    tensor.data_location = TensorProto.EXTERNAL
    tensor.external_data.add(key="location", value="/etc/passwd")
    with pytest.raises(ModelError, match="another file"):
        OnnxClassifier(save(tmp_path, proto, "ext.onnx"))


def test_a_file_too_big_is_refused_before_reading(tmp_path):
    path = tmp_path / "huge.onnx"
    with path.open("wb") as f:
        f.truncate(2 << 20)
    with pytest.raises(ModelError, match="too big"):
        OnnxClassifier(path)


def test_shapes_other_than_the_contract_are_refused(tmp_path):
    proto = shipped()
    proto.graph.input[0].type.tensor_type.shape.dim[1].dim_value = 10**9
    with pytest.raises(ModelError, match="graph input"):
        OnnxClassifier(save(tmp_path, proto))
    proto = shipped()
    proto.graph.input[0].type.tensor_type.shape.dim[1].dim_value = F   # the contract's input, as it stands
    proto.graph.output[2].type.tensor_type.shape.dim[1].dim_value = 3000
    with pytest.raises(ModelError, match="graph outputs"):
        OnnxClassifier(save(tmp_path, proto))


@pytest.mark.parametrize("key, value, words", [
    ("classes", "5", "'classes' must be a list"),
    ("classes", '{"flat": 1}', "'classes' must be a list"),
    ("classes", '["flat", 3, null]', "'classes' must be a list"),
    ("classes", "[[[[[[", "'classes' is not JSON"),
    ("classes", "[" * 100000 + "]" * 100000, "'classes'"),
    ("features", "3", "'features' must be a list"),
    ("features", '"max_height_mm"', "'features' must be a list"),
    ("min_probability", "[1]", "'min_probability' must be a number"),
    ("min_probability", "nan", "'min_probability' must be a finite number"),
    ("min_probability", "NaN", "'min_probability' must be a finite number"),
    ("min_probability", "0", "'min_probability' is 0.0"),
    ("min_probability", "1.5", "'min_probability' is 1.5"),
    ("max_novelty", "inf", "'max_novelty' must be a finite number"),
    ("max_novelty", "1e400", "'max_novelty' must be a finite number"),
    ("max_novelty", "1e30", "'max_novelty' is 1e+30"),
    ("max_novelty", "-1", "'max_novelty' is -1.0"),
    ("max_novelty", "true", "'max_novelty' must be a number"),
])
def test_metadata_of_the_wrong_type_or_range(tmp_path, key, value, words):
    with pytest.raises(ModelError, match=words.replace("[", r"\[").replace("+", r"\+")) as exc:
        OnnxClassifier(save(tmp_path, shipped(), meta={key: value}))
    assert "m.onnx" in str(exc.value)


def test_the_shipped_model_passes_the_checks_and_still_classifies():
    summary = check_model_bytes(DEFAULT_MODEL.read_bytes(), DEFAULT_MODEL)
    assert summary.classes == json.loads(META["classes"])
    assert (summary.min_probability, summary.max_novelty) == (float(META["min_probability"]), float(META["max_novelty"]))
    model = OnnxClassifier(DEFAULT_MODEL)
    assert model.classes == summary.classes
    # A flat part in the middle of the training ranges is named; a NaN feature is unknown.
    x = np.zeros((2, F), np.float32)
    preds = model.predict(x)
    assert len(preds) == 2
    x[1, 0] = np.nan
    assert model.predict(x)[1].class_name == "unknown"


@pytest.mark.parametrize("seed", range(3))
def test_damaged_models_are_refused_cleanly(tmp_path, seed):
    """Random byte damage to the shipped file: loaded or refused with ModelError, never another exception."""
    data = bytearray(DEFAULT_MODEL.read_bytes())
    rng = np.random.default_rng(seed)
    path = tmp_path / "damaged.onnx"
    for _ in range(60):
        damaged = bytearray(data)
        for pos in rng.integers(0, len(data), size=int(rng.integers(1, 8))):
            damaged[pos] = int(rng.integers(0, 256))
        path.write_bytes(bytes(damaged))
        try:
            OnnxClassifier(path)
        except ModelError:
            pass

"""Writes a PartModel as an ONNX graph (onnx.helper), checked with onnx.checker, its contract in the metadata."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from .contract import FORMAT, INPUT, OPSET, OUTPUT_EXCURSION, OUTPUT_NOVELTY, OUTPUT_PROBABILITIES
from .model import PartModel


def to_onnx(model: PartModel) -> onnx.ModelProto:
    """The graph: softmax(standardised class features @ W + b), and each feature's excursion from each class's envelope."""
    n_features = len(model.feature_names)
    n_classes = len(model.classes)
    idx = np.array([model.feature_names.index(name) for name in model.class_features], dtype=np.int64)

    def const(name, array, dtype=np.float32):
        return numpy_helper.from_array(np.asarray(array, dtype=dtype), name)

    initializers = [
        const("class_feature_index", idx, np.int64),
        const("mean", model.mean), const("scale", model.scale),
        const("weights", model.weights), const("bias", model.bias),
        const("lower", model.lower), const("upper", model.upper), const("tolerance", model.tolerance),
        const("zero", 0.0), const("axis1", [1], np.int64),
    ]
    nodes = [
        helper.make_node("Gather", [INPUT, "class_feature_index"], ["class_x"], axis=1),
        helper.make_node("Sub", ["class_x", "mean"], ["centred"]),
        helper.make_node("Div", ["centred", "scale"], ["standard"]),
        helper.make_node("MatMul", ["standard", "weights"], ["product"]),
        helper.make_node("Add", ["product", "bias"], ["logits"]),
        helper.make_node("Softmax", ["logits"], [OUTPUT_PROBABILITIES], axis=1),
        # Envelope: features (N, 1, F) against the per-class bounds (C, F) -> (N, C, F) -> max over F.
        helper.make_node("Unsqueeze", [INPUT, "axis1"], ["x3"]),
        helper.make_node("Sub", ["lower", "x3"], ["below"]),
        helper.make_node("Sub", ["x3", "upper"], ["above"]),
        helper.make_node("Max", ["below", "above", "zero"], ["outside"]),
        helper.make_node("Div", ["outside", "tolerance"], [OUTPUT_EXCURSION]),
        helper.make_node("ReduceMax", [OUTPUT_EXCURSION], [OUTPUT_NOVELTY], axes=[2], keepdims=0),
    ]
    graph = helper.make_graph(
        nodes, "stripeline_part_classifier",
        inputs=[helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["N", n_features])],
        outputs=[helper.make_tensor_value_info(OUTPUT_PROBABILITIES, TensorProto.FLOAT, ["N", n_classes]),
                 helper.make_tensor_value_info(OUTPUT_NOVELTY, TensorProto.FLOAT, ["N", n_classes]),
                 helper.make_tensor_value_info(OUTPUT_EXCURSION, TensorProto.FLOAT, ["N", n_classes, n_features])],
        initializer=initializers)
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="stripeline", producer_version="0.1.0",
                              doc_string="Part classifier: logistic regression with per-class feature envelope.")
    # onnxruntime 1.31 reads IR version 10 (onnx 1.23 writes 11 by default).
    proto.ir_version = 10
    metadata = {
        "stripeline.format": FORMAT,
        "classes": json.dumps(model.classes),
        "features": json.dumps(model.feature_names),
        "class_features": json.dumps(model.class_features),
        "min_probability": repr(float(model.min_probability)),
        "max_novelty": repr(float(model.max_novelty)),
        "provenance": json.dumps(model.provenance, sort_keys=True),
    }
    onnx.helper.set_model_props(proto, metadata)
    onnx.checker.check_model(proto, full_check=True)
    return proto


def save(model: PartModel, path) -> Path:
    """Write the checked ONNX file; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(to_onnx(model).SerializeToString())
    return path

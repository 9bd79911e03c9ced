"""A part model file checked before onnxruntime sees it: size, graph, op set, shapes and typed metadata.

onnxruntime runs whatever graph a file holds, and a Loop of 10^12 iterations or a tensor of 10^12
elements hangs or exhausts the station while it loads or on its first part. So the file is read here
first, with a minimal protobuf reader (the `onnx` package is only for writing models), and refused
unless it is the graph `stripeline train` writes: the exporter's ops only (no Loop, Scan, If or any
subgraph), a bounded node count, small initializers held in the file, one float input [N, features] and
the contract's outputs [N, C], [N, C], [N, C, F]. What remains is a fixed, small amount of arithmetic per part.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from ..errors import StripelineError
from ..parts.classes import UNKNOWN
from . import contract


class ModelError(StripelineError):
    """A classifier model file is missing, corrupt or does not fit this station's features."""


MAX_MODEL_BYTES = 1 << 20    # the shipped model is 2 KB; a retrained one grows with the classes only
MAX_NODES = 64               # the exporter writes 12
MAX_CLASSES = 64
MAX_DIM = 64                 # any initializer dimension (classes, features)
MAX_INITIALIZER_ELEMENTS = 1 << 16
MAX_METADATA_CHARS = 1 << 16
# The ops stripeline.edge.learn.export writes, in the default domain; nothing else runs.
ALLOWED_OPS = frozenset({"Gather", "Sub", "Div", "MatMul", "Add", "Softmax", "Unsqueeze", "Max", "ReduceMax"})
FLOAT, INT64 = 1, 7          # TensorProto.DataType
# Probability floor and novelty ceiling a model may carry: inside these `unknown` still works.
MAX_NOVELTY_RANGE = (1e-3, 1e3)


@dataclass(frozen=True)
class ModelSummary:
    """What the checks read from the file: the contract's metadata, already typed."""

    classes: list[str]
    min_probability: float
    max_novelty: float
    metadata: dict


# ---- the protobuf wire format, just what ONNX's ModelProto needs --------------------------------

class _Malformed(Exception):
    pass


def _varint(buf: bytes, pos: int, end: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if pos >= end or shift > 63:
            raise _Malformed(f"a number runs past its field at byte {pos}")
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7


def _fields(buf: bytes, start: int, end: int):
    """(field number, wire type, value) of one message: value an int, or (start, end) of a length-delimited field."""
    pos = start
    while pos < end:
        key, pos = _varint(buf, pos, end)
        number, wire = key >> 3, key & 7
        if number == 0:
            raise _Malformed(f"field number 0 at byte {pos}")
        if wire == 0:
            value, pos = _varint(buf, pos, end)
        elif wire == 1:
            if pos + 8 > end:
                raise _Malformed(f"a 64-bit field runs past the end at byte {pos}")
            value, pos = int.from_bytes(buf[pos:pos + 8], "little"), pos + 8
        elif wire == 2:
            length, pos = _varint(buf, pos, end)
            if pos + length > end:
                raise _Malformed(f"a field of {length} bytes runs past its message at byte {pos}")
            value, pos = (pos, pos + length), pos + length
        elif wire == 5:
            if pos + 4 > end:
                raise _Malformed(f"a 32-bit field runs past the end at byte {pos}")
            value, pos = int.from_bytes(buf[pos:pos + 4], "little"), pos + 4
        else:
            raise _Malformed(f"wire type {wire} at byte {pos}")
        yield number, wire, value


def _text(buf: bytes, span) -> str:
    if not isinstance(span, tuple):
        raise _Malformed("a string field holds a number")
    try:
        return buf[span[0]:span[1]].decode("utf-8")
    except UnicodeDecodeError:
        raise _Malformed(f"a string at byte {span[0]} is not UTF-8") from None


def _signed(value: int) -> int:
    return value - (1 << 64) if value >= 1 << 63 else value


def _ints(buf: bytes, wire: int, value) -> list[int]:
    """A repeated int64 field: one varint, or a packed run of them."""
    if wire == 0:
        return [_signed(value)]
    if wire != 2:
        raise _Malformed("an integer list of the wrong wire type")
    out, pos = [], value[0]
    while pos < value[1]:
        v, pos = _varint(buf, pos, value[1])
        out.append(_signed(v))
    return out


def _span(wire: int, value) -> tuple[int, int]:
    if wire != 2:
        raise _Malformed("a message field of the wrong wire type")
    return value


# ---- the checks ----------------------------------------------------------------------------------

def check_model_bytes(data: bytes, path) -> ModelSummary:
    """The file's contract if it is a graph `stripeline train` could have written, else ModelError saying why."""
    if len(data) > MAX_MODEL_BYTES:
        raise ModelError(f"{path}: {len(data)} bytes is too big for a part classifier (at most {MAX_MODEL_BYTES}); "
                         f"rebuild it with `stripeline train`")
    try:
        model = _read_model(data)
    except _Malformed as exc:
        raise ModelError(f"{path}: not a valid ONNX model ({exc}); the file may be truncated or corrupt: rebuild it "
                         f"with `stripeline train`") from None
    meta = model["metadata"]
    fmt = meta.get("stripeline.format")
    family = contract.FORMAT.rsplit("/", 1)[0] + "/"
    if isinstance(fmt, str) and fmt.startswith(family) and fmt != contract.FORMAT:
        raise ModelError(f"{path}: a part classifier of another feature contract (format {fmt!r}, this station "
                         f"reads {contract.FORMAT!r}): its features are computed differently now; retrain it with "
                         f"`stripeline train`")
    if fmt != contract.FORMAT:
        raise ModelError(f"{path}: not a stripeline part classifier (format {fmt!r}, expected {contract.FORMAT!r}); "
                         f"train one with `stripeline train`")
    classes, min_probability, max_novelty = _contract(meta, path)
    _check_graph(model, len(classes), path)
    return ModelSummary(classes, min_probability, max_novelty, meta)


def _read_model(buf: bytes) -> dict:
    if not buf:
        raise _Malformed("the file is empty")
    model = {"opsets": [], "metadata": {}, "graph": None}
    for number, wire, value in _fields(buf, 0, len(buf)):
        if number == 8:  # opset_import
            domain, version = "", None
            for n, w, v in _fields(buf, *_span(wire, value)):
                if n == 1:
                    domain = _text(buf, v)
                elif n == 2 and w == 0:
                    version = v
            model["opsets"].append((domain, version))
        elif number == 14:  # metadata_props
            key = val = ""
            for n, w, v in _fields(buf, *_span(wire, value)):
                if n == 1:
                    key = _text(buf, v)
                elif n == 2:
                    val = _text(buf, v)
            if len(val) > MAX_METADATA_CHARS:
                raise _Malformed(f"metadata {key!r} of {len(val)} characters")
            model["metadata"][key] = val
        elif number == 7:  # graph
            if model["graph"] is not None:
                raise _Malformed("two graphs")
            model["graph"] = _read_graph(buf, _span(wire, value))
    if model["graph"] is None:
        raise _Malformed("no graph")
    return model


def _read_graph(buf: bytes, span) -> dict:
    graph = {"nodes": [], "initializers": [], "inputs": [], "outputs": []}
    for number, wire, value in _fields(buf, *span):
        if number == 1:
            if len(graph["nodes"]) >= MAX_NODES:
                raise _Malformed(f"more than {MAX_NODES} nodes")
            graph["nodes"].append(_read_node(buf, _span(wire, value)))
        elif number == 5:
            graph["initializers"].append(_read_tensor(buf, _span(wire, value)))
        elif number == 15:
            raise _Malformed("sparse initializers")
        elif number in (11, 12):
            graph["inputs" if number == 11 else "outputs"].append(_read_value_info(buf, _span(wire, value)))
    return graph


def _read_node(buf: bytes, span) -> dict:
    node = {"op": "", "domain": "", "inputs": [], "subgraph": False}
    for number, wire, value in _fields(buf, *span):
        if number == 4:
            node["op"] = _text(buf, value)
        elif number == 7:
            node["domain"] = _text(buf, value)
        elif number == 1:
            node["inputs"].append(_text(buf, value))
        elif number == 5:  # attribute: a graph (g = 6, graphs = 11) makes it a control-flow node
            for n, _, _ in _fields(buf, *_span(wire, value)):
                if n in (6, 11):
                    node["subgraph"] = True
    return node


def _read_tensor(buf: bytes, span) -> dict:
    tensor = {"name": "", "dims": [], "type": 0, "external": False}
    for number, wire, value in _fields(buf, *span):
        if number == 1:
            tensor["dims"] += _ints(buf, wire, value)
        elif number == 2 and wire == 0:
            tensor["type"] = value
        elif number == 8:
            tensor["name"] = _text(buf, value)
        elif number == 13 or (number == 14 and wire == 0 and value == 1):
            tensor["external"] = True
    return tensor


def _read_value_info(buf: bytes, span) -> dict:
    info = {"name": "", "type": None, "dims": None}
    for number, wire, value in _fields(buf, *span):
        if number == 1:
            info["name"] = _text(buf, value)
        elif number == 2:
            for n, w, v in _fields(buf, *_span(wire, value)):
                if n != 1:  # only tensor types
                    continue
                for n2, w2, v2 in _fields(buf, *_span(w, v)):
                    if n2 == 1 and w2 == 0:
                        info["type"] = v2
                    elif n2 == 2:
                        info["dims"] = []
                        for n3, w3, v3 in _fields(buf, *_span(w2, v2)):
                            if n3 != 1:
                                continue
                            dim = None  # symbolic
                            for n4, w4, v4 in _fields(buf, *_span(w3, v3)):
                                if n4 == 1 and w4 == 0:
                                    dim = _signed(v4)
                            info["dims"].append(dim)
    return info


def _check_graph(model: dict, n_classes: int, path) -> None:
    opsets = model["opsets"]
    if [d for d, _ in opsets if d not in ("", "ai.onnx")] or [v for d, v in opsets if v != contract.OPSET]:
        raise ModelError(f"{path}: model uses operator sets {opsets}, expected only ('', {contract.OPSET}); "
                         f"rebuild it with `stripeline train`")
    graph = model["graph"]
    for node in graph["nodes"]:
        if node["subgraph"] or node["domain"] not in ("", "ai.onnx") or node["op"] not in ALLOWED_OPS:
            raise ModelError(f"{path}: model holds a {node['domain'] + '.' if node['domain'] else ''}{node['op']} "
                             f"node{' with a subgraph' if node['subgraph'] else ''}; a part classifier uses only "
                             f"{sorted(ALLOWED_OPS)} (no loops or branches): refused unloaded, rebuild it with "
                             f"`stripeline train`")
    total = 0
    for tensor in graph["initializers"]:
        dims = tensor["dims"]
        if tensor["external"]:
            raise ModelError(f"{path}: initializer {tensor['name']!r} keeps its data in another file; a part "
                             f"classifier is one self-contained file")
        if tensor["type"] not in (FLOAT, INT64) or len(dims) > 3 or any(not 0 <= d <= MAX_DIM for d in dims):
            raise ModelError(f"{path}: initializer {tensor['name']!r} of type {tensor['type']} and shape {dims} is "
                             f"not one a part classifier holds (float or int64, at most 3 dimensions of {MAX_DIM})")
        total += math.prod(dims)
    if total > MAX_INITIALIZER_ELEMENTS:
        raise ModelError(f"{path}: initializers hold {total} numbers, more than a part classifier's "
                         f"{MAX_INITIALIZER_ELEMENTS}")
    n_features = len(contract.FEATURE_NAMES)
    inputs = [i for i in graph["inputs"] if i["name"] not in {t["name"] for t in graph["initializers"]}]
    want_in = [(contract.INPUT, FLOAT, [None, n_features])]
    got_in = [(i["name"], i["type"], _dims(i["dims"])) for i in inputs]
    if got_in != want_in:
        raise ModelError(f"{path}: graph input {got_in} does not match the contract's {want_in} (N parts of "
                         f"{n_features} features); rebuild it with `stripeline train`")
    want_out = [(contract.OUTPUT_PROBABILITIES, FLOAT, [None, n_classes]),
                (contract.OUTPUT_NOVELTY, FLOAT, [None, n_classes]),
                (contract.OUTPUT_EXCURSION, FLOAT, [None, n_classes, n_features])]
    got_out = [(o["name"], o["type"], _dims(o["dims"])) for o in graph["outputs"]]
    if got_out != want_out:
        raise ModelError(f"{path}: graph outputs {got_out}, expected {want_out} for {n_classes} classes and "
                         f"{n_features} features")


def _dims(dims):
    """A declared shape with the batch dimension (symbolic or any size) as None."""
    if dims is None:
        return None
    return [None] + list(dims[1:]) if dims else []


def _contract(meta: dict, path) -> tuple[list[str], float, float]:
    """classes, min_probability, max_novelty from the metadata, each of the type and range the runner needs."""
    def parsed(key):
        if key not in meta:
            raise ModelError(f"{path}: model metadata incomplete ({key!r} missing); rebuild it with `stripeline train`")
        try:
            return json.loads(meta[key])
        except (ValueError, RecursionError):
            raise ModelError(f"{path}: model metadata {key!r} is not JSON ({meta[key][:60]!r}); rebuild it with "
                             f"`stripeline train`") from None

    classes, features = parsed("classes"), parsed("features")
    if not isinstance(classes, list) or not all(isinstance(c, str) and c for c in classes):
        raise ModelError(f"{path}: model metadata 'classes' must be a list of class names, got {meta['classes'][:60]!r}")
    if not isinstance(features, list) or not all(isinstance(f, str) for f in features):
        raise ModelError(f"{path}: model metadata 'features' must be a list of feature names, got "
                         f"{meta['features'][:60]!r}")
    names = contract.FEATURE_NAMES
    if list(features) != list(names):
        missing = [f for f in names if f not in features]
        extra = [f for f in features if f not in names]
        detail = (f"missing {missing}" if missing else "") + (f" unknown {extra}" if extra else "") or "order differs"
        raise ModelError(f"{path}: model was trained on other features than this station computes "
                         f"({detail.strip()}); retrain it with `stripeline train`")
    if not classes or len(classes) > MAX_CLASSES or len(set(classes)) != len(classes) or UNKNOWN in classes:
        raise ModelError(f"{path}: model classes {classes!r} must be 1..{MAX_CLASSES} distinct names, none of them "
                         f"{UNKNOWN!r}")
    min_probability = _metadata_number(meta, "min_probability", path)
    max_novelty = _metadata_number(meta, "max_novelty", path)
    if not 0 < min_probability <= 1:
        raise ModelError(f"{path}: model metadata 'min_probability' is {min_probability}; it must be more than 0 "
                         f"and at most 1 (a part below it is unknown)")
    lo, hi = MAX_NOVELTY_RANGE
    if not lo <= max_novelty <= hi:
        raise ModelError(f"{path}: model metadata 'max_novelty' is {max_novelty}; it must be {lo:g}..{hi:g} "
                         f"tolerances (a part beyond it is unknown)")
    return classes, min_probability, max_novelty


def _metadata_number(meta: dict, key: str, path) -> float:
    """A finite number from its metadata text (the exporter writes repr(float))."""
    if key not in meta:
        raise ModelError(f"{path}: model metadata incomplete ({key!r} missing); rebuild it with `stripeline train`")
    try:
        out = float(meta[key])
    except ValueError:
        raise ModelError(f"{path}: model metadata {key!r} must be a number, got {meta[key][:60]!r}") from None
    if not math.isfinite(out):
        raise ModelError(f"{path}: model metadata {key!r} must be a finite number, got {meta[key][:60]!r}")
    return out

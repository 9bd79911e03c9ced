"""The layout's rules, read from the source: imports run one way between the parts, no module cycles, and
every third-party import is one the importing part declares (its pyproject.toml or a part it depends on)."""

from __future__ import annotations

import ast
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PARTS = ("proto", "edge", "host", "sim")
# Which parts each part may import (directly or lazily, inside a function alike).
ALLOWED = {"proto": set(), "edge": {"proto"}, "host": {"proto"}, "sim": {"edge", "host", "proto"}}
# Import name -> the distribution that provides it.
DISTRIBUTION_OF = {"numpy": "numpy", "cv2": "opencv-python-headless", "scipy": "scipy", "serial": "pyserial",
                   "usb": "pyusb", "onnxruntime": "onnxruntime", "onnx": "onnx", "zenoh": "eclipse-zenoh",
                   "aiohttp": "aiohttp", "jsonschema": "jsonschema", "tqdm": "tqdm"}
STDLIB = set(sys.stdlib_module_names)


def _module_name(path: Path) -> str:
    parts = list(path.with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _sources() -> dict[str, tuple[str, Path]]:
    """module name -> (part, file) for every module of every part."""
    found = {}
    for part in PARTS:
        root = REPO / part
        for path in sorted((root / "stripeline").rglob("*.py")):
            found[_module_name(path.relative_to(root))] = (part, path)
    return found


SOURCES = _sources()


def _imports(module: str, path: Path) -> list[str]:
    """Every module `module` imports, wherever in the file (lazy imports count: they run too)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            # `from pkg import sub` imports the submodule when there is one
            subs = [f"{target}.{alias.name}" for alias in node.names if f"{target}.{alias.name}" in SOURCES]
            out += subs or [target]
    return out


GRAPH = {module: _imports(module, path) for module, (_, path) in SOURCES.items()}


def _part_of(module: str) -> str | None:
    bits = module.split(".")
    return bits[1] if len(bits) > 1 and bits[0] == "stripeline" and bits[1] in PARTS else None


def test_every_part_has_code():
    for part in PARTS:
        assert any(p == part for p, _ in SOURCES.values()), f"no modules found under {part}/stripeline/{part}"
    assert not (REPO / "stripeline").exists(), "the old single-distribution tree stripeline/ is back"
    for part in PARTS:
        assert not (REPO / part / "stripeline" / "__init__.py").exists(), \
            f"{part}/stripeline/__init__.py would break the shared namespace package"


def test_imports_run_one_way_between_parts():
    wrong = []
    for module, targets in GRAPH.items():
        here = SOURCES[module][0]
        for target in targets:
            there = _part_of(target)
            if target.startswith("stripeline") and there is None:
                wrong.append(f"{module} imports {target}, which is in no part")
            elif there and there != here and there not in ALLOWED[here]:
                wrong.append(f"{module} ({here}) imports {target} ({there})")
    assert not wrong, "imports against the layout (sim -> edge -> proto, host -> proto):\n" + "\n".join(wrong)


def test_no_import_cycles():
    inside = {m: [t for t in ts if t in SOURCES] for m, ts in GRAPH.items()}
    # Tarjan's strongly connected components; any component of two or more modules is a cycle
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in inside[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(inside):
        if v not in index:
            visit(v)
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def _declared(part: str) -> set[str]:
    """Distributions a part may import: its own dependencies and extras, and those of the parts it depends on."""
    data = tomllib.loads((REPO / part / "pyproject.toml").read_text())["project"]
    names = set()
    requirements = list(data.get("dependencies", []))
    for extra in data.get("optional-dependencies", {}).values():
        requirements += extra
    for req in requirements:
        name = req.split(";")[0].split("==")[0].split(">")[0].split("<")[0].split("[")[0].strip()
        names.add(name)
    for other in PARTS:
        if f"stripeline-{other}" in names:
            names |= _declared(other)
    return names


@pytest.mark.parametrize("part", PARTS)
def test_third_party_imports_are_declared(part):
    declared = _declared(part)
    missing = set()
    for module, targets in GRAPH.items():
        if SOURCES[module][0] != part:
            continue
        for target in targets:
            top = target.split(".")[0]
            if top in STDLIB or top == "stripeline" or top == "__future__":
                continue
            dist = DISTRIBUTION_OF.get(top)
            if dist is None:
                missing.add(f"{module} imports {top}, which no part declares (add it to DISTRIBUTION_OF and a pyproject)")
            elif dist not in declared:
                missing.add(f"{module} imports {top} ({dist}), not declared by stripeline-{part}")
    assert not missing, "\n".join(sorted(missing))


def test_host_needs_no_image_or_model_libraries():
    """A plant PC installs the host alone: no OpenCV, NumPy, SciPy, ONNX anywhere in it."""
    heavy = {"cv2", "numpy", "scipy", "onnxruntime", "onnx"}
    found = sorted(f"{m} imports {t}" for m, ts in GRAPH.items() if SOURCES[m][0] == "host"
                   for t in ts if t.split(".")[0] in heavy)
    assert not found, "\n".join(found)
    declared = _declared("host")
    assert not declared & {DISTRIBUTION_OF[h] for h in heavy}, declared


def test_running_a_model_needs_no_onnx():
    """onnx is the training extra: only the module that writes models may import it."""
    found = sorted(m for m, ts in GRAPH.items() if SOURCES[m][0] == "edge" and "onnx" in {t.split(".")[0] for t in ts}
                   and m != "stripeline.edge.learn.export")
    assert not found, f"modules importing onnx outside stripeline.edge.learn.export: {found}"

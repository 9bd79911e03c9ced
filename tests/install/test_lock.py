"""requirements.lock pins the whole tree: every package the four parts (with the extras make setup asks for) and the
test suite pull in, directly or not, at one version, the one this venv runs; the parts' own pins agree with it,
and it pins nothing that nobody needs."""

from __future__ import annotations

import re
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[2]
LOCK = REPO / "requirements.lock"
PARTS = ("proto", "edge", "host", "sim")
# what make setup installs (PART_REQS): the parts with these extras, and the test suite's requirements
ROOTS = ["stripeline-proto[zenoh]", "stripeline-edge[train]", "stripeline-host", "stripeline-sim"]
TOOLS = {"pip", "setuptools"}       # pinned for installing and building, needed by no package


def locked() -> dict[str, str]:
    pins = {}
    for number, line in enumerate(LOCK.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)", line.strip())
        assert m, f"requirements.lock:{number}: not a name==version pin: {line!r}"
        name = canonicalize_name(m.group(1))
        assert name not in pins, f"requirements.lock:{number}: {name} pinned twice"
        pins[name] = m.group(2)
    return pins


def test_the_lock_is_only_exact_pins_and_pins_the_tools():
    pins = locked()
    assert TOOLS <= set(pins), "pip and the build backend (setuptools) are pinned too"


def test_the_lock_pins_the_whole_tree_at_the_versions_installed():
    """Walk the dependency tree from what make setup installs; every package met is locked at its installed
    version, and every locked package is met."""
    pins = locked()
    env = default_environment()
    roots = [Requirement(r) for r in ROOTS]
    roots += [Requirement(line) for line in (REPO / "tests" / "requirements.txt").read_text().splitlines()
              if line.strip() and not line.startswith("#")]
    seen, todo = set(), [(r, "make setup") for r in roots]
    while todo:
        req, parent = todo.pop()
        name = canonicalize_name(req.name)
        key = (name, frozenset(req.extras))
        if key in seen:
            continue
        seen.add(key)
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            raise AssertionError(f"{req} is needed but not installed: run make setup") from None
        if not name.startswith("stripeline-"):
            assert name in pins, f"{name} (needed by {parent}) is not in requirements.lock: run make lock"
            assert pins[name] == dist.version, f"{name}: locked {pins[name]}, installed {dist.version}: make setup"
        for line in dist.requires or []:
            sub = Requirement(line)
            extras = req.extras or {""}
            if sub.marker is None or any(sub.marker.evaluate({**env, "extra": extra}) for extra in extras):
                todo.append((sub, name))
    needed = {name for name, _ in seen}
    unused = set(pins) - needed - TOOLS
    assert not unused, f"requirements.lock pins what nothing needs: {sorted(unused)} (make lock after removing it)"


def test_each_parts_own_pins_agree_with_the_lock():
    pins = locked()
    for part in PARTS:
        project = tomllib.loads((REPO / part / "pyproject.toml").read_text())["project"]
        reqs = list(project.get("dependencies", []))
        for extra in project.get("optional-dependencies", {}).values():
            reqs += extra
        for line in reqs:
            req = Requirement(line)
            name = canonicalize_name(req.name)
            if name.startswith("stripeline-"):
                continue
            versions = [s.version for s in req.specifier if s.operator == "=="]
            assert versions, f"{part}/pyproject.toml: {line!r} is not pinned (==)"
            assert pins.get(name) == versions[0], f"{part}/pyproject.toml pins {line!r}, the lock {pins.get(name)}"

"""The four wheels, built from a copy of the checkout as a release would build them (`pip wheel`, the build backend
pinned by requirements.lock), carry what they need (the compiled peak kernel, the firmware image `make -C mcu`
builds, the page and its bundled libraries), install into a fresh venv from the lock, and that venv runs the whole
simulated station: `stripeline demo --headless --duration 30` measures the demo's parts as their truth says.

Dependencies come through pip as configured (the registries, pip's cache), pinned by -c requirements.lock.
About 2 minutes: the wheels ~20 s, the install ~50 s, the demo ~35 s.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.install
REPO = Path(__file__).resolve().parents[2]
PARTS = ("proto", "edge", "host", "sim")
LOCK = REPO / "requirements.lock"
DEMO_EP = "tcp/127.0.0.1:17593"
DEMO_S = 30
# What a checkout holds beside the sources that no wheel is built from: caches, build outputs of editable
# installs and of `make -C mcu` (the wheel build must make these itself).
NOT_SOURCES = ("*.egg-info", "build", "__pycache__", "*.pyc", "_peaks_kernel*", "conveyor.ihx", "conveyor.sha256")


def run(cmd, timeout=300, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, **kw)


def clean_env(home: Path) -> dict:
    """The environment of a fresh user: own HOME and caches, no stripeline overrides, nothing from this venv."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("STRIPELINE_", "PYTHON", "VIRTUAL_ENV", "XDG_CACHE_HOME"))}
    home.mkdir(parents=True, exist_ok=True)
    env.update(HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"))
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if not p.startswith(sys.prefix))
    return env


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(source copy, {part: wheel}, venv) for the wheels built from a copy of the checkout and installed together."""
    if shutil.which("sdcc") is None or shutil.which("s51") is None:
        pytest.fail("sdcc and s51 are needed (the sim wheel builds the firmware; the demo runs it): `make sysdeps`")
    root = tmp_path_factory.mktemp("wheels")
    src = root / "src"
    for part in (*PARTS, "mcu"):
        shutil.copytree(REPO / part, src / part, ignore=shutil.ignore_patterns(*NOT_SOURCES))
    wheels = root / "wheels"
    made = run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--build-constraint", LOCK, "-w", wheels,
                *[src / p for p in PARTS]], timeout=600)
    assert made.returncode == 0, f"pip wheel failed:\n{made.stdout[-3000:]}\n{made.stderr[-3000:]}"
    found = {}
    for part in PARTS:
        [found[part]] = wheels.glob(f"stripeline_{part}-*.whl")
    venv = root / "venv"
    made = run([sys.executable, "-m", "venv", venv], timeout=120)
    assert made.returncode == 0, made.stderr
    pip = run([venv / "bin" / "python", "-m", "pip", "install", "-q", "--disable-pip-version-check",
               "-c", LOCK, *found.values()], timeout=900, env=clean_env(root / "home"))
    assert pip.returncode == 0, f"pip install of the wheels failed:\n{pip.stdout[-3000:]}\n{pip.stderr[-3000:]}"
    [site] = (venv / "lib").glob("python3*/site-packages")
    print(f"\nwheels: {', '.join(f'{w.name} {w.stat().st_size // 1024} KB' for w in found.values())}; "
          f"the whole station installed: site-packages {run(['du', '-sm', site]).stdout.split()[0]} MB (du -sm)")
    return src, found, venv


def names(wheel: Path) -> set[str]:
    with zipfile.ZipFile(wheel) as z:
        return set(z.namelist())


def test_each_wheel_carries_every_file_of_its_part(built):
    """Whatever a part's package folder holds (the page, vendor libraries and licences, recipes, models) is in its
    wheel: a file the code reads at run time cannot be left behind by a package-data pattern."""
    src, wheels, _ = built
    for part in PARTS:
        package = src / part
        wanted = {p.relative_to(package).as_posix() for p in (package / "stripeline").rglob("*") if p.is_file()}
        missing = wanted - names(wheels[part])
        assert not missing, f"{wheels[part].name} lacks {sorted(missing)}"


def test_the_edge_wheel_has_the_compiled_kernel_and_its_stamp(built):
    _, wheels, _ = built
    inside = names(wheels["edge"])
    libs = [n for n in inside if re.fullmatch(r"stripeline/edge/laser/_peaks_kernel\..*\.so", n)]
    assert len(libs) == 1, sorted(n for n in inside if "laser/" in n)
    with zipfile.ZipFile(wheels["edge"]) as z:
        stamp = json.loads(z.read("stripeline/edge/laser/_peaks_kernel.json"))
        source = z.read("stripeline/edge/laser/_peaks.c")
    assert stamp["source_sha256"] == hashlib.sha256(source).hexdigest()
    assert stamp["library"] == libs[0].rpartition("/")[2]
    assert "-linux_" in wheels["edge"].name or "-macosx_" in wheels["edge"].name   # tagged for its platform


def test_the_sim_wheel_has_the_firmware_that_make_built_from_these_sources(built):
    """The image in the wheel is the one `make -C mcu` built in the copy (no image was copied in), with sums
    that match the copy's sources."""
    src, wheels, _ = built
    with zipfile.ZipFile(wheels["sim"]) as z:
        image = z.read("stripeline/sim/firmware/conveyor.ihx")
        sums = z.read("stripeline/sim/firmware/conveyor.sha256").decode()
    assert image == (src / "mcu" / "build" / "conveyor.ihx").read_bytes()
    assert image.startswith(b":") and image.rstrip().endswith(b":00000001FF")     # Intel HEX, with its end record
    listed = dict(reversed(line.split(maxsplit=1)) for line in sums.splitlines())
    assert listed.pop("build/conveyor.ihx") == hashlib.sha256(image).hexdigest()
    assert {"main_8051.c", "conveyor.c", "conveyor.h", "../proto/stripeline_proto.h"} <= set(listed)
    for name, digest in listed.items():
        assert hashlib.sha256((src / "mcu" / name).read_bytes()).hexdigest() == digest, name


def test_the_sim_wheel_refuses_an_image_that_is_not_its_own(tmp_path):
    """Built without a checkout beside it (an sdist), the image must match its own sums; a changed one stops the
    build with the reason."""
    image = Path("sim/stripeline/sim/firmware/conveyor.ihx")
    assert (REPO / image).is_file(), "no packaged firmware image: run `make -C mcu`"
    shutil.copytree(REPO / "sim", tmp_path / "sim", ignore=shutil.ignore_patterns(*NOT_SOURCES[:4]))
    (tmp_path / image).write_text((REPO / image).read_text().replace(":00000001FF", ":0100000000FF\n:00000001FF"))
    made = run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--build-constraint", LOCK,
                "-w", tmp_path / "wheels", tmp_path / "sim"], timeout=300)
    assert made.returncode != 0 and "is not the one" in made.stdout + made.stderr, made.stdout + made.stderr
    assert not list((tmp_path / "wheels").glob("*.whl"))


def test_the_sim_wheel_build_stops_when_the_firmware_does_not_build(tmp_path):
    """From a checkout, a firmware that does not compile stops the wheel (no old image is shipped instead)."""
    src = tmp_path / "src"
    for part in ("sim", "mcu", "proto"):
        shutil.copytree(REPO / part, src / part, ignore=shutil.ignore_patterns(*NOT_SOURCES))
    (src / "mcu" / "crc16.c").write_text((src / "mcu" / "crc16.c").read_text() + "\nthis is not C;\n")
    made = run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--build-constraint", LOCK,
                "-w", tmp_path / "wheels", src / "sim"], timeout=300)
    said = made.stdout + made.stderr
    assert made.returncode != 0 and "make -C" in said and "failed" in said and "crc16.c" in said, said


def test_the_installed_station_runs_the_demo_on_its_own_kernel_and_firmware(built, tmp_path):
    """From the fresh venv, outside the checkout, as a new user: the C kernel and the firmware come from the
    installed packages, nothing is compiled into the home folder, and the demo measures its parts correctly."""
    from stripeline.sim.demo import DemoScene

    _, _, venv = built
    home = tmp_path / "home"
    env = clean_env(home)
    python, exe = venv / "bin" / "python", venv / "bin" / "stripeline"
    [site] = (venv / "lib").glob("python3*/site-packages")

    kernel = run([python, "-m", "stripeline.edge.laser.native"], cwd=tmp_path, env=env)
    assert kernel.returncode == 0, kernel.stderr
    assert f"C peak kernel: {site}/stripeline/edge/laser/_peaks_kernel." in kernel.stdout, kernel.stdout
    firmware = run([python, "-c", "from stripeline.sim.hil import ensure_firmware; print(ensure_firmware())"],
                   cwd=tmp_path, env=env)
    assert firmware.returncode == 0, firmware.stderr
    assert firmware.stdout.strip() == f"{site}/stripeline/sim/firmware/conveyor.ihx"

    demo = run([exe, "demo", "--headless", "--duration", DEMO_S, "-l", DEMO_EP], timeout=DEMO_S + 120,
               cwd=tmp_path, env=env)
    assert demo.returncode == 0, f"{demo.stdout[-3000:]}\n{demo.stderr[-3000:]}"
    assert "C peak kernel unavailable" not in demo.stderr, demo.stderr
    assert not (home / ".cache" / "stripeline").exists(), "something was compiled into the home folder"
    parts = [(int(seq), cls, float(mm)) for seq, cls, mm in
             re.findall(r"^part #(\d+)\s+(\S+)\s+(?:pass|fail)\s+max\s+([\d.]+) mm", demo.stdout, re.M)]
    summary = re.search(r"^demo: (\d+) parts in", demo.stdout, re.M)
    assert summary and int(summary.group(1)) == len(parts), demo.stdout
    # ~15 parts/min at the demo's 45 mm/s: 30 s measure 6-9 of them; fewer means the installed station is broken
    assert len(parts) >= 5, demo.stdout

    # the demo's own scene (seed 1) is the truth: the parts in belt order, each class and height from its shape
    truth = DemoScene(seed=1).truth
    matched, at = 0, 0
    for seq, cls, mm in parts:
        # in belt order; a part the station lost (at most one in a row) is skipped, never a wrong one accepted
        for index in (at, at + 1):
            if index < len(truth) and truth[index]["class"] == cls and abs(truth[index]["max_height_mm"] - mm) <= 0.5:
                matched, at = matched + 1, index + 1
                break
        else:
            pytest.fail(f"part #{seq} ({cls}, {mm} mm) is none of the next parts on the belt: "
                        f"{truth[at:at + 2]}\n{demo.stdout}")
    assert matched == len(parts)

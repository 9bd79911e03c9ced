"""What an install refuses: a C peak kernel that is missing, stale, unreadable or built for another CPU (numpy runs
instead, saying why), and a firmware image that no longer matches its sources (sums written by sha256sum, as
`make -C mcu` writes them)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from stripeline.edge.laser import native, peaks
from stripeline.sim import firmware

REPO = Path(__file__).resolve().parents[2]


# ---- the C peak kernel ------------------------------------------------------------------------------------

@pytest.fixture
def kernel_dir(tmp_path):
    """A copy of this checkout's built kernel (the editable install's), its stamp and its source."""
    path, why = native.locate(native.HERE)
    assert path is not None, f"the editable install built no kernel here: {why}"
    for name in (path.name, native.STAMP, native.SOURCE.name):
        shutil.copy2(native.HERE / name, tmp_path / name)
    return tmp_path


def test_the_built_kernel_is_found_with_its_stamp(kernel_dir):
    path, why = native.locate(kernel_dir)
    assert why is None and path.parent == kernel_dir and path.name.startswith(native.LIBRARY_NAME)


def test_no_kernel_says_it_was_not_built(tmp_path):
    path, why = native.locate(tmp_path)
    assert path is None and "not built" in why and "reinstall" in why


def test_an_edited_source_makes_the_kernel_stale(kernel_dir):
    source = kernel_dir / native.SOURCE.name
    source.write_text(source.read_text() + "\n/* edited after the build */\n")
    path, why = native.locate(kernel_dir)
    assert path is None and "stale" in why and str(source) in why and "make setup" in why


@pytest.mark.parametrize("stamp", ["", "{not json", '{"march": "native"}'])
def test_an_unreadable_stamp_is_refused(kernel_dir, stamp):
    (kernel_dir / native.STAMP).write_text(stamp)
    path, why = native.locate(kernel_dir)
    assert path is None and native.STAMP in why


def test_a_native_build_from_another_cpu_is_refused(kernel_dir, monkeypatch):
    stamp = json.loads((kernel_dir / native.STAMP).read_text())
    here = native.cpu_flags()
    if stamp["march"] != "native" or here is None:
        pytest.skip("the kernel here was not built with -march=native on a CPU whose flags can be read")
    stamp["cpu_flags"] = sorted(here | {"avx10_9_imaginary"})
    (kernel_dir / native.STAMP).write_text(json.dumps(stamp))
    path, why = native.locate(kernel_dir)
    assert path is None and "another CPU" in why and "avx10_9_imaginary" in why and "STRIPELINE_MARCH" in why
    # a CPU with more flags than the build's runs it
    stamp["cpu_flags"] = sorted(here)[: len(here) // 2]
    (kernel_dir / native.STAMP).write_text(json.dumps(stamp))
    assert native.locate(kernel_dir)[1] is None


def test_a_missing_kernel_falls_back_to_numpy_saying_why(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("STRIPELINE_PEAKS", raising=False)
    monkeypatch.setattr(native, "_LOADED", {})
    monkeypatch.setattr(native, "HERE", tmp_path)           # an install whose build had no C compiler
    monkeypatch.setattr(peaks, "_NOTED", [])
    extractor = peaks.PeakExtractor((120, 160))
    assert extractor.backend == "numpy"
    err = capsys.readouterr().err
    assert "numpy" in err and "not built" in err
    with pytest.raises(RuntimeError, match="not built"):
        peaks.PeakExtractor((120, 160), backend="native")
    frame = np.zeros((120, 160), np.uint8)
    frame[60:63] = 200                                     # a stripe over rows 60-62: centre 61
    position, _ = extractor(frame)
    assert np.nanmax(np.abs(position - 61.0)) < 0.05


def test_the_report_command_says_which_extractor_runs():
    out = subprocess.run([native.sys.executable, "-m", "stripeline.edge.laser.native"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("C peak kernel: ") and native.LIBRARY_NAME in out.stdout


# ---- the firmware image -----------------------------------------------------------------------------------

@pytest.fixture
def checkout(tmp_path):
    """A small mcu/ with sources and an image in a package folder, summed by sha256sum as the Makefile does."""
    mcu, package = tmp_path / "mcu", tmp_path / "firmware"
    (mcu / "build").mkdir(parents=True)
    package.mkdir()
    (tmp_path / "proto").mkdir()
    (mcu / "Makefile").write_text("all:\n")
    (mcu / "main.c").write_text("void main(void) {}\n")
    (mcu / "pins.h").write_text("#define LED 4\n")
    (tmp_path / "proto" / "wire.h").write_text("#define SOF 0xA5\n")
    (mcu / "build" / "conveyor.ihx").write_text(":0300000002000BF0\n:00000001FF\n")
    sums = subprocess.run(["sha256sum", "main.c", "pins.h", "../proto/wire.h", "build/conveyor.ihx"], cwd=mcu,
                          capture_output=True, text=True, check=True).stdout
    (package / firmware.SUMS).write_text(sums)
    shutil.copy2(mcu / "build" / "conveyor.ihx", package / firmware.IMAGE)
    return mcu, package / firmware.IMAGE


def test_an_image_that_matches_its_sources_passes(checkout):
    mcu, image = checkout
    assert firmware.stale(image, mcu) is None
    assert firmware.stale(image, None) is None


@pytest.mark.parametrize("edited", ["main.c", "pins.h", "../proto/wire.h"])
def test_an_edited_source_makes_the_image_stale(checkout, edited):
    mcu, image = checkout
    (mcu / edited).write_text((mcu / edited).read_text() + "/* later */\n")
    why = firmware.stale(image, mcu)
    assert why and "stale" in why and str((mcu / edited).resolve()) in why and "make -C mcu" in why
    assert firmware.stale(image, None) is None     # installed: no sources to compare, the image is its own


def test_a_removed_source_is_named(checkout):
    mcu, image = checkout
    (mcu / "pins.h").unlink()
    assert "pins.h, which is gone" in firmware.stale(image, mcu)


def test_an_image_that_is_not_the_summed_one_is_refused(checkout):
    mcu, image = checkout
    image.write_text(":00000001FF\n")
    for where in (mcu, None):
        assert "is not the one" in firmware.stale(image, where)


def test_missing_or_broken_sums_are_refused(checkout):
    mcu, image = checkout
    sums = image.with_name(firmware.SUMS)
    sums.write_text("not a sum line\n")
    assert "unreadable" in firmware.stale(image, mcu) and ":1:" in firmware.stale(image, mcu)
    sums.unlink()
    assert f"no {firmware.SUMS}" in firmware.stale(image, mcu)


def test_a_folder_without_a_makefile_is_not_a_checkout(checkout):
    mcu, image = checkout
    (mcu / "Makefile").unlink()
    (mcu / "main.c").write_text("changed\n")
    assert firmware.stale(image, mcu) is None


def test_this_checkouts_packaged_image_is_what_make_built_from_its_sources():
    """After `make -C mcu` (make test runs it first) the packaged image is build/conveyor.ihx and matches mcu/."""
    image = firmware.image_path()
    assert image.is_file(), "no packaged firmware image: run `make -C mcu`"
    assert image == REPO / "sim" / "stripeline" / "sim" / "firmware" / firmware.IMAGE
    assert firmware.stale(image) is None, firmware.stale(image)
    assert image.read_bytes() == (REPO / "mcu" / "build" / "conveyor.ihx").read_bytes()


def test_the_emulator_refuses_a_stale_packaged_image(checkout, monkeypatch):
    from stripeline.sim import hil

    mcu, image = checkout
    monkeypatch.delenv(hil.FIRMWARE_ENV, raising=False)
    monkeypatch.setattr(hil, "PACKAGED_FIRMWARE", image)
    monkeypatch.setattr(firmware, "CHECKOUT_MCU", mcu)
    assert hil.ensure_firmware() == image
    (mcu / "main.c").write_text("void main(void) { for (;;); }\n")
    with pytest.raises(hil.HilError, match="stale.*main.c.*make -C mcu"):
        hil.ensure_firmware()
    other = mcu / "build" / "conveyor.ihx"                 # an image named on purpose is the user's choice
    assert hil.ensure_firmware(other) == other

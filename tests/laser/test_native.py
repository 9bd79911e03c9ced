"""The C peak kernel's build and install (laser/native.py, edge/setup.py): this checkout runs the kernel built from
its own _peaks.c, the source compiles with warnings as errors, a kernel that fails to compile fails the install
(a missing compiler does not), and the acceptance level the kernel measures on each frame is numpy's bit for bit."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stripeline.edge.laser import native
from stripeline.edge.laser.peaks import PeakExtractor

SETUP = Path(native.__file__).resolve().parents[3] / "setup.py"     # edge/setup.py
GCC = shutil.which("gcc")


def test_this_checkout_runs_the_kernel_built_from_its_own_source():
    path, why = native.locate(native.HERE)
    assert path is not None, f"{why} (after editing _peaks.c: `make setup`)"
    lib, why = native.load()
    assert lib is not None, why


@pytest.mark.skipif(GCC is None, reason="no gcc")
def test_the_kernel_compiles_clean_with_warnings_as_errors(tmp_path):
    for march in ("native", "x86-64-v2"):
        out = subprocess.run([GCC, "-O3", f"-march={march}", "-std=c99", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC",
                              "-o", str(tmp_path / "k.so"), str(native.SOURCE), "-lm"], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]


def _build(tmp_path, source: str, **env):
    """edge/setup.py's build_ext on `source` in a scratch tree: (return code, output, libraries built)."""
    laser = tmp_path / "stripeline" / "edge" / "laser"
    laser.mkdir(parents=True)
    (laser / "_peaks.c").write_text(source)
    shutil.copy(SETUP, tmp_path / "setup.py")
    out = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=tmp_path, capture_output=True,
                         text=True, env={**__import__("os").environ, **env}, timeout=120)
    return out.returncode, out.stdout + out.stderr, sorted(p.name for p in laser.glob("_peaks_kernel*.so"))


@pytest.mark.skipif(GCC is None, reason="no gcc")
def test_a_kernel_that_fails_to_compile_fails_the_build_loudly(tmp_path):
    rc, out, libs = _build(tmp_path, native.SOURCE.read_text() + "\nthis is not C;\n", CC=GCC)
    assert rc != 0 and not libs
    assert "C peak kernel" in out and "failed to build" in out and "STRIPELINE_KERNEL=optional" in out


def test_without_a_compiler_the_build_goes_on_without_the_kernel(tmp_path):
    rc, out, libs = _build(tmp_path, native.SOURCE.read_text(), CC=str(tmp_path / "no-such-cc"))
    assert rc == 0 and not libs, out[-2000:]


@pytest.mark.skipif(native.load()[0] is None, reason="the C peak kernel is not built")
@pytest.mark.parametrize("dtype, width", [(np.uint8, 200), (np.uint16, 200), (np.uint8, 8300)])
def test_the_kernels_acceptance_level_is_numpys(dtype, width):
    """levels=None: the kernel measures each frame's noise itself; the peaks are those of numpy's levels, exactly.
    (8300 columns: the 8-bit counts' byte counters are emptied mid-row.)"""
    rng = np.random.default_rng(4)
    scale = 257 if dtype == np.uint16 else 1
    frames = []
    for sigma in (0.0, 0.6, 2.5, 9.0):      # quiet (the floor), quantisation, camera noise, a noisy frame
        frame = 30 * scale + rng.normal(0, sigma * scale, (96, width))
        frame[40:44, 20:180] += 40 * scale     # a stripe (its quality follows the level: 40 / (4 x level))
        frame[rng.integers(0, 96, 40), rng.integers(0, width, 40)] = 250 * scale   # hot pixels (the robust cut)
        frames.append(np.clip(np.round(frame), 0, 255 * scale).astype(dtype))
    frames = np.stack(frames)
    extractor = PeakExtractor(frames.shape[1:], dtype, backend="native")
    levels = extractor.levels(frames)
    assert len(set(levels.tolist())) >= 3                       # the frames' levels differ: the noise is measured
    for got, want in zip(extractor.batch(frames), extractor.batch(frames, levels=levels)):
        np.testing.assert_array_equal(got, want)
    # and a level between two frames' noise moves the result (the kernel does use the level it measures)
    _, q_low = extractor.batch(frames, levels=np.full(len(frames), levels.min(), np.float32))
    _, q_own = extractor.batch(frames)
    assert not np.array_equal(q_low, q_own)

"""Builds stripeline-edge's C peak kernel (stripeline/edge/laser/_peaks.c) at install/wheel time, for native.py.

The kernel is plain C called through ctypes (no Python C API), built as a shared library named like an extension
module (`_peaks_kernel.<EXT_SUFFIX>`, so the wheel is tagged for its platform) with a stamp beside it
(`_peaks_kernel.json`: the source's sha256, the -march it was built for and that CPU) which native.py checks
before loading it. Everything else about the distribution is in pyproject.toml.
"""

import hashlib
import json
import os
import shutil
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

SOURCE = "stripeline/edge/laser/_peaks.c"
NAME = "stripeline.edge.laser._peaks_kernel"
STAMP = "_peaks_kernel.json"
# -march=native doubles the kernel's speed on this class of CPU (10.6k vs 5.9k profiles/s at 752x480 for the
# x86-64 baseline): the edge board builds its own wheel. A wheel meant for another machine is built with
# STRIPELINE_MARCH set (x86-64-v2, armv8-a, ...); native.py refuses a -march=native build on a CPU unlike its own.
MARCH = os.environ.get("STRIPELINE_MARCH", "native")
# -fno-wrapv undoes the -fwrapv of Python's own CFLAGS (which come first): the kernel was tuned without it.
CFLAGS = ["-O3", f"-march={MARCH}", "-fno-math-errno", "-fno-wrapv", "-std=c99"]


def cpu_flags() -> list[str] | None:
    """The build CPU's feature flags (what -march=native code may use); native.py checks the running CPU has them."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return sorted(set(line.split(":", 1)[-1].split()))
    except OSError:
        pass
    return None


class BuildKernel(build_ext):
    """build_ext for a ctypes library: no PyInit_ export asked for, and the stamp written beside the library."""

    def get_export_symbols(self, ext):
        return []

    @staticmethod
    def write_stamp(library: Path) -> None:
        stamp = {"source_sha256": hashlib.sha256(Path(SOURCE).read_bytes()).hexdigest(), "march": MARCH,
                 "cpu_flags": cpu_flags() if MARCH == "native" else None, "cflags": CFLAGS, "library": library.name}
        library.with_name(STAMP).write_text(json.dumps(stamp, indent=1) + "\n")

    def build_extension(self, ext):
        try:
            super().build_extension(ext)        # raises on failure; build_ext only warns for an optional one
        except Exception as exc:
            # Optional means "no C compiler here": then the package installs and runs its peaks on numpy (saying
            # so). A compiler that is there and fails is a broken _peaks.c or toolchain: fail the install loudly
            # (it used to report success and leave the old library, which the runtime then called stale).
            compiler = getattr(getattr(self, "compiler", None), "compiler_so", None) or ["cc"]
            if shutil.which(compiler[0]) is None or os.environ.get("STRIPELINE_KERNEL") == "optional":
                raise
            raise SystemExit(f"error: the C peak kernel {SOURCE} failed to build with {compiler[0]} ({exc}); fix it, "
                             f"or set STRIPELINE_KERNEL=optional to install without it (peaks then run on numpy)") from exc
        self.write_stamp(Path(self.get_ext_fullpath(ext.name)))
        self.built = getattr(self, "built", set()) | {ext.name}

    def copy_extensions_to_source(self):
        # an editable install builds in build/ and copies the library into the source tree: its stamp goes too
        super().copy_extensions_to_source()
        if NAME in getattr(self, "built", ()):   # a failed build leaves the old library and its old stamp
            self.write_stamp(Path(self.get_ext_fullpath(NAME)))   # in place here: the path in the source tree


setup(
    # optional: without a C compiler the package installs all the same, and runs its peaks on numpy (saying so);
    # with one, a failed build fails the install (BuildKernel.build_extension)
    ext_modules=[Extension(NAME, sources=[SOURCE], extra_compile_args=CFLAGS, libraries=["m"], optional=True)],
    cmdclass={"build_ext": BuildKernel},
)

"""The C peak kernel (_peaks.c): built with the system's gcc into a per-user cache, loaded with ctypes.

numpy cannot reach 10,000 profiles/s at 752x480 on one core (its per-call cost and the gathers cap the
vectorised path near 5-7k/s on this machine), so the extraction has a small C twin (2-3x faster). `make setup` builds it
(`python -m stripeline.edge.laser.native`); otherwise the first use does. If gcc is missing or the build
fails, `load()` returns None with the reason and peaks.py says once on stderr that it runs on numpy.
Set STRIPELINE_PEAKS=numpy to force the numpy path.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("_peaks.c")
FLAGS = ["-O3", "-march=native", "-fPIC", "-shared", "-fno-math-errno", "-std=c99"]


class _Params(ctypes.Structure):
    _fields_ = [("k", ctypes.c_int), ("min_level", ctypes.c_float), ("max_sigma", ctypes.c_float),
                ("reflection_ratio", ctypes.c_float), ("gauss_max_sigma", ctypes.c_float),
                ("double_mode", ctypes.c_int), ("saturation", ctypes.c_float), ("min_sigma", ctypes.c_float), ("guard", ctypes.c_int)]


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "stripeline"


def _cpu_flags() -> bytes:
    """-march=native code is only for this kind of CPU: its flags go into the library's name."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line.encode()
    except OSError:
        pass
    return platform.processor().encode() + platform.machine().encode()


def library_path() -> Path:
    digest = hashlib.sha256(SOURCE.read_bytes() + " ".join(FLAGS).encode() + _cpu_flags()).hexdigest()[:16]
    return cache_dir() / f"slpeaks-{digest}.so"


def build() -> Path:
    """Compile the kernel (if not built yet) and return the library's path; raises OSError on failure."""
    target = library_path()
    if target.is_file():
        return target
    compiler = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if compiler is None:
        raise OSError("no C compiler (gcc) on PATH")
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        out = Path(tmp) / target.name
        result = subprocess.run([compiler, *FLAGS, str(SOURCE), "-o", str(out), "-lm"], capture_output=True, text=True)
        if result.returncode != 0:
            raise OSError(f"{compiler} failed: {result.stderr.strip()[:300]}")
        os.replace(out, target)  # atomic: parallel first uses never see half a library
    return target


_LOADED: dict = {}


def load():
    """(library, None) or (None, reason). Cached per process."""
    if "lib" in _LOADED:
        return _LOADED["lib"], _LOADED["why"]
    lib, why = None, None
    if os.environ.get("STRIPELINE_PEAKS", "").lower() == "numpy":
        why = "STRIPELINE_PEAKS=numpy"
    else:
        try:
            lib = ctypes.CDLL(str(build()))
            vp, ci = ctypes.c_void_p, ctypes.c_int
            for name in ("sl_peaks_batch_u8", "sl_peaks_batch_u16"):
                func = getattr(lib, name)
                func.restype = ci
                func.argtypes = [vp, ci, ci, ci, ci, ctypes.c_long, vp, vp, vp, vp] + [vp] * 8
        except OSError as exc:
            lib, why = None, str(exc)
    _LOADED["lib"], _LOADED["why"] = lib, why
    return lib, why


class NativePeaks:
    """Per-frame calls into the kernel with work buffers allocated once."""

    def __init__(self, lib, shape, dtype, params, saturation: float, scale: float) -> None:
        height, width = shape
        self.shape = shape
        self.dtype = np.dtype(dtype)
        self.func = lib.sl_peaks_batch_u8 if self.dtype == np.uint8 else lib.sl_peaks_batch_u16
        mode = {"reject": 0, "lower_row": 1, "higher_row": 2}[params.double]
        self.params = _Params(int(params.half_window), float(params.min_level * scale), float(params.max_sigma_px),
                              float(params.reflection_ratio), float(params.gauss_max_sigma_px), mode, float(saturation),
                              float(params.min_sigma_px), int(params.rival_guard_px))
        n_blocks = (height + 3) // 4
        # work buffers: column max, best block, window's first/last block, block maxima, rival, its block
        self._buffers = [np.empty(width, np.uint16) for _ in range(4)] + [np.empty((n_blocks, width), np.uint16)] \
            + [np.empty(width, np.uint16) for _ in range(2)] \
            + [np.empty((2 * int(params.half_window) + 1 + 5) * width, np.float32)]  # the window fits' rows
        self._work = [a.ctypes.data for a in self._buffers]
        self._params_ptr = ctypes.addressof(self.params)

    def batch(self, frames: np.ndarray, levels: np.ndarray):
        """Frames (N, H, W), C-contiguous rows, and each frame's least accepted contrast (N,) ->
        (position (N, W), quality (N, W)) float32, one call."""
        n = len(frames)
        height, width = self.shape
        position = np.empty((n, width), np.float32)
        quality = np.empty((n, width), np.float32)
        levels = np.ascontiguousarray(levels, dtype=np.float32)
        if levels.shape != (n,):
            raise ValueError(f"one acceptance level per frame: {levels.shape} for {n} frames")
        item = frames.itemsize
        status = self.func(frames.ctypes.data, n, height, width, frames.strides[1] // item, frames.strides[0] // item,
                           self._params_ptr, levels.ctypes.data, position.ctypes.data, quality.ctypes.data, *self._work)
        if status != 0:
            raise ValueError("peak kernel refused the frames (window larger than the image)")
        return position, quality


if __name__ == "__main__":
    try:
        print(f"built {build()}")
    except OSError as exc:
        print(f"stripeline: C peak kernel not built ({exc}); the numpy extractor will be used", file=sys.stderr)

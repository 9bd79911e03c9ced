"""The C peak kernel (_peaks.c), built by the package's build backend (edge/setup.py) and loaded with ctypes.

numpy cannot reach 10,000 profiles/s at 752x480 on one core (its per-call cost and the gathers cap the
vectorised path near 5-7k/s on this machine), so the extraction has a small C twin (2-3x faster). `pip install`
(and `make setup`, editable) compiles it beside this file as `_peaks_kernel.<EXT_SUFFIX>`, with a stamp
`_peaks_kernel.json` naming the source's sha256, its -march and the build CPU's flags. Nothing is compiled at run
time: if the library is missing, stale (the _peaks.c beside it changed: a source checkout after an edit) or built
with -march=native for a CPU this one is not, `load()` returns None with the reason and peaks.py says once on
stderr that it runs on numpy. Set STRIPELINE_PEAKS=numpy to force the numpy path.
`python -m stripeline.edge.laser.native` says which path this install takes, and why.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.machinery
import json
import os
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "_peaks.c"
LIBRARY_NAME = "_peaks_kernel"          # edge/setup.py's extension name (stripeline.edge.laser._peaks_kernel)
STAMP = f"{LIBRARY_NAME}.json"            # written beside the library by edge/setup.py
REBUILD = "reinstall stripeline-edge (`make setup` in a checkout, else `pip install` it again) with a C compiler"


class _Params(ctypes.Structure):
    _fields_ = [("k", ctypes.c_int), ("min_level", ctypes.c_float), ("max_sigma", ctypes.c_float),
                ("reflection_ratio", ctypes.c_float), ("gauss_max_sigma", ctypes.c_float),
                ("double_mode", ctypes.c_int), ("saturation", ctypes.c_float), ("min_sigma", ctypes.c_float), ("guard", ctypes.c_int),
                ("side_cols", ctypes.c_int), ("side_px", ctypes.c_float), ("side_gap", ctypes.c_float)]


class _Roi(ctypes.Structure):
    _fields_ = [("margin", ctypes.c_int), ("edge", ctypes.c_int), ("refresh", ctypes.c_int), ("max_research", ctypes.c_int),
                ("noise_rows", ctypes.c_int * 4), ("snr", ctypes.c_double), ("floor", ctypes.c_double),
                ("scale", ctypes.c_double)]


ROI_STATS = ("frames", "full", "refresh", "lost", "columns", "column_rows", "since_full", "primed", "grown")  # the kernel's int64 stats


def cpu_flags() -> set[str] | None:
    """This CPU's feature flags (Linux), or None when they cannot be read."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return set(line.split(":", 1)[-1].split())
    except OSError:
        pass
    return None


def locate(folder: Path) -> tuple[Path | None, str | None]:
    """(the built kernel in `folder`, None) or (None, why it cannot be used). Loads nothing."""
    found = [folder / f"{LIBRARY_NAME}{suffix}" for suffix in importlib.machinery.EXTENSION_SUFFIXES]
    found = [path for path in found if path.is_file()]
    if not found:
        return None, f"the C peak kernel was not built into this install ({LIBRARY_NAME}*.so missing in {folder}): {REBUILD}"
    stamp_path = folder / STAMP
    try:
        stamp = json.loads(stamp_path.read_text())
        source_sha, march = stamp["source_sha256"], stamp["march"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return None, f"the C peak kernel's stamp {stamp_path} is missing or unreadable ({exc}): {REBUILD}"
    source = folder / SOURCE.name
    if source.is_file() and hashlib.sha256(source.read_bytes()).hexdigest() != source_sha:
        return None, f"the C peak kernel is stale: {source} changed since it was built: {REBUILD}"
    built_for, here = stamp.get("cpu_flags"), cpu_flags()
    if march == "native" and built_for is not None and here is not None and not set(built_for) <= here:
        missing = sorted(set(built_for) - here)
        return None, (f"the C peak kernel was built with -march=native on another CPU (this one lacks "
                      f"{', '.join(missing[:6])}{' ...' if len(missing) > 6 else ''}): build the wheel on this machine, "
                      f"or with STRIPELINE_MARCH set to a target both CPUs have")
    return found[0], None


_LOADED: dict = {}


def load():
    """(library, None) or (None, reason). Cached per process."""
    if "lib" in _LOADED:
        return _LOADED["lib"], _LOADED["why"]
    lib, why = None, None
    if os.environ.get("STRIPELINE_PEAKS", "").lower() == "numpy":
        why = "STRIPELINE_PEAKS=numpy"
    else:
        path, why = locate(HERE)
        if path is not None:
            try:
                lib = ctypes.CDLL(str(path))
                vp, ci = ctypes.c_void_p, ctypes.c_int
                for name in ("sl_peaks_batch_u8", "sl_peaks_batch_u16"):
                    func = getattr(lib, name)
                    func.restype = ci
                    func.argtypes = [vp, ci, ci, ci, ci, ctypes.c_long, vp, vp, vp, vp, vp] + [vp] * 8
                for name in ("sl_peaks_roi_u8", "sl_peaks_roi_u16"):
                    func = getattr(lib, name)
                    func.restype = ci
                    func.argtypes = [vp, ci, ci, ci, ci, ctypes.c_long, vp, vp, vp, vp, vp, vp, vp] + [vp] * 12
            except (OSError, AttributeError) as exc:
                lib, why = None, f"the C peak kernel {path} does not load ({exc}): {REBUILD}"
    _LOADED["lib"], _LOADED["why"] = lib, why
    return lib, why


class NativePeaks:
    """Per-frame calls into the kernel with work buffers allocated once."""

    def __init__(self, lib, shape, dtype, params, saturation: float, scale: float, *, noise_rows) -> None:
        height, width = shape
        self.shape = shape
        self.dtype = np.dtype(dtype)
        self.func = lib.sl_peaks_batch_u8 if self.dtype == np.uint8 else lib.sl_peaks_batch_u16
        mode = {"reject": 0, "lower_row": 1, "higher_row": 2}[params.double]
        self.params = _Params(int(params.half_window), float(params.min_level * scale), float(params.max_sigma_px),
                              float(params.reflection_ratio), float(params.gauss_max_sigma_px), mode, float(saturation),
                              float(params.min_sigma_px), int(params.rival_guard_px), int(params.side_support_cols),
                              float(params.side_support_px), float(params.side_min_gap_px))
        n_blocks = (height + 3) // 4
        # work buffers: column max, best block, window's first/last block, block maxima, rival, its block
        self._buffers = [np.empty(width, np.uint16) for _ in range(4)] + [np.empty((n_blocks, width), np.uint16)] \
            + [np.empty(width, np.uint16) for _ in range(2)] \
            + [np.empty((2 * int(params.half_window) + 1 + 8) * width, np.float32)]  # the window fits' rows, 6 sums, side stripes
        self._work = [a.ctypes.data for a in self._buffers]
        self._params_ptr = ctypes.addressof(self.params)
        # each frame's acceptance level, measured in C when batch() is given none (peaks.frame_noise's rows and
        # arithmetic; only the noise fields of the ROI's settings are read)
        self.noise = _Roi(1, 0, 1, 0, (ctypes.c_int * len(noise_rows))(*(int(r) for r in noise_rows)),
                          float(params.snr), float(params.min_level * scale), float(scale))
        self._noise_ptr = ctypes.addressof(self.noise)
        self._roi_func = lib.sl_peaks_roi_u8 if self.dtype == np.uint8 else lib.sl_peaks_roi_u16
        self._roi_buffers = None   # each column's window (first, last block), the columns to fit, their slots: made when used

    def batch(self, frames: np.ndarray, levels: np.ndarray | None = None):
        """Frames (N, H, W), C-contiguous rows, and each frame's least accepted contrast (N,) (None: measured on
        each frame in C, as PeakExtractor.levels) -> (position (N, W), quality (N, W)) float32, one call."""
        n = len(frames)
        height, width = self.shape
        position = np.empty((n, width), np.float32)
        quality = np.empty((n, width), np.float32)
        if levels is not None:
            levels = np.ascontiguousarray(levels, dtype=np.float32)
            if levels.shape != (n,):
                raise ValueError(f"one acceptance level per frame: {levels.shape} for {n} frames")
        item = frames.itemsize
        status = self.func(frames.ctypes.data, n, height, width, frames.strides[1] // item, frames.strides[0] // item,
                           self._params_ptr, None if levels is None else levels.ctypes.data, self._noise_ptr,
                           position.ctypes.data, quality.ctypes.data, *self._work)
        if status != 0:
            raise ValueError(f"peak kernel refused the frames (status {status}: window larger than the image, "
                             f"or noise rows outside it)")
        return position, quality


    def roi_batch(self, frames: np.ndarray, roi: _Roi, prev: np.ndarray, stats: np.ndarray, levels: np.ndarray | None = None):
        """Frames (N, H, W) in order, each searched in per-column windows round the previous frame's stripe
        (`prev` (W,) float32, updated to the newest frame's; `stats` int64 ROI_STATS, updated): as batch().
        levels: each frame's least accepted contrast; None: measured on each frame in C (as levels())."""
        n = len(frames)
        height, width = self.shape
        if self._roi_buffers is None:
            self._roi_buffers = [np.empty(width, np.uint16) for _ in range(4)]   # first, last, cols, slot
            self._roi_work = self._work + [b.ctypes.data for b in self._roi_buffers]   # (each .ctypes costs ~1 us a call)
        position = np.empty((n, width), np.float32)
        quality = np.empty((n, width), np.float32)
        if levels is not None:
            levels = np.ascontiguousarray(levels, dtype=np.float32)
        if (levels is not None and levels.shape != (n,)) or prev.shape != (width,) or prev.dtype != np.float32 \
                or stats.shape != (len(ROI_STATS),) or stats.dtype != np.int64:
            raise ValueError("ROI batch: one level per frame, prev (W,) float32 and stats int64 are needed")
        item = frames.itemsize
        status = self._roi_func(frames.ctypes.data, n, height, width, frames.strides[1] // item, frames.strides[0] // item,
                                self._params_ptr, None if levels is None else levels.ctypes.data, ctypes.addressof(roi), prev.ctypes.data,
                                stats.ctypes.data, position.ctypes.data, quality.ctypes.data, *self._roi_work)
        if status != 0:
            raise ValueError(f"peak kernel refused the ROI search (status {status}: window larger than the image, "
                             f"or an image over 65,000 rows)")
        return position, quality


def main() -> int:
    """Say which peak extractor this install runs, and why; exit 1 when it falls back to numpy."""
    lib, why = load()
    if lib is None:
        print(f"stripeline: C peak kernel unavailable ({why}); the numpy extractor will be used", file=sys.stderr)
        return 1
    print(f"C peak kernel: {lib._name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The daemon process's native memory: a snapshot (RSS anon/file, glibc's heap, arenas, threads, fds) and glibc's trim."""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import re
import sys


class _Mallinfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]


def _libc():
    """glibc, or None (musl, macOS: no mallinfo2/malloc_trim; the snapshot then has /proc's figures only)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.mallinfo2.restype = _Mallinfo2
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        libc.malloc_trim.restype = ctypes.c_int
        libc.malloc_info.argtypes = [ctypes.c_int, ctypes.c_void_p]
        libc.open_memstream.restype = ctypes.c_void_p
        libc.open_memstream.argtypes = [ctypes.POINTER(ctypes.c_char_p), ctypes.POINTER(ctypes.c_size_t)]
        libc.fclose.argtypes = [ctypes.c_void_p]
        libc.free.argtypes = [ctypes.c_void_p]
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.mallopt.restype = ctypes.c_int
        return libc
    except (OSError, AttributeError):
        return None


_LIBC = _libc()


M_ARENA_MAX = -8          # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3


def tune(*, arena_max: int | None = None, mmap_threshold: int | None = None) -> dict:
    """Set glibc's allocator for a long-running daemon, before its threads start; what was set is returned.
    A setting the environment already makes (MALLOC_ARENA_MAX, MALLOC_MMAP_THRESHOLD_) is left to it."""
    done: dict = {}
    if _LIBC is None:
        return done
    for name, param, value, env in (("arena_max", M_ARENA_MAX, arena_max, "MALLOC_ARENA_MAX"),
                                    ("mmap_threshold", M_MMAP_THRESHOLD, mmap_threshold, "MALLOC_MMAP_THRESHOLD_")):
        if value is not None and env not in os.environ and _LIBC.mallopt(param, int(value)) == 1:
            done[name] = int(value)
    return done


def trim() -> bool:
    """Give glibc's free heap pages back to the system in every arena (malloc_trim(0)); True if it released any.
    Freed memory inside an arena is otherwise kept: with several threads making numpy temporaries, each thread's
    arena keeps its high-water mark, and the free gaps between live blocks stay resident."""
    return bool(_LIBC.malloc_trim(0)) if _LIBC is not None else False


def rss_mib() -> float:
    """This process's resident set now (MiB), from /proc/self/statm (cheap: one read); 0 where there is none."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return 0.0


def _smaps_rollup(pid: int | str) -> dict:
    out = {}
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                k, _, v = line.partition(":")
                if k in ("Rss", "Anonymous", "Pss_Anon", "Pss_File", "Swap"):
                    out[k.lower() + "_mib"] = round(int(v.split()[0]) / 1024.0, 2)
    except (OSError, ValueError, IndexError):
        pass
    return out


def _arenas() -> dict:
    """From malloc_info's XML: the number of arenas and the bytes each holds from the system (mmap'd heaps and
    the main arena's brk), and how much of it is free inside them."""
    if _LIBC is None:
        return {}
    buf, size = ctypes.c_char_p(), ctypes.c_size_t()
    fp = _LIBC.open_memstream(ctypes.byref(buf), ctypes.byref(size))
    if not fp:
        return {}
    try:
        _LIBC.malloc_info(0, fp)
    finally:
        _LIBC.fclose(fp)
    try:
        xml = ctypes.string_at(buf, size.value).decode("ascii", "replace")
    finally:
        _LIBC.free(buf)
    heaps = re.split(r'<heap nr="\d+">', xml)[1:]
    current = []
    for h in heaps:
        m = re.search(r'<system type="current" size="(\d+)"/>', h)
        current.append(int(m.group(1)) if m else 0)
    return {"arenas": len(heaps), "arena_mib": [round(c / 2**20, 1) for c in current]}


def snapshot(pid: int | str = "self") -> dict:
    """This process's memory now: RSS split into anonymous and file-backed (smaps_rollup), glibc's heap
    (mallinfo2: in use, free inside the heap, mmap'd blocks), its arenas, and the threads and fds open."""
    out = _smaps_rollup(pid)
    try:
        out["threads"] = len(os.listdir(f"/proc/{pid}/task"))
        out["fds"] = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        pass
    if pid == "self" and _LIBC is not None:
        m = _LIBC.mallinfo2()
        out |= {"heap_in_use_mib": round(m.uordblks / 2**20, 2), "heap_free_mib": round(m.fordblks / 2**20, 2),
                "heap_mmap_mib": round(m.hblkhd / 2**20, 2), "heap_mmap_blocks": m.hblks,
                "heap_system_mib": round(m.arena / 2**20, 2)}
        out |= _arenas()
    return out

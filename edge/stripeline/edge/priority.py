"""A thread's own nice value (Linux: set by the thread's id), for the threads on a part's path to its result."""

from __future__ import annotations

import os
import threading


def set_thread_nice(nice: int) -> str | None:
    """Give the calling thread nice value `nice` (0: leave it). None when set, else why not (the system's reason).

    A part's result waits on three threads in turn: the MCU link's reader (the closing frame's trigger report), the
    processing thread (its cut) and the part flusher (its publication). Each must run at the priority asked for
    (config processing.nice), or the one left behind holds up the others (a priority inversion: processing at -10
    waiting for a report read at 0)."""
    nice = int(nice)
    if nice == 0:
        return None
    if not hasattr(os, "setpriority"):
        return "this system has no per-thread priority"
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except OSError as exc:   # lowering a nice value needs CAP_SYS_NICE (or RLIMIT_NICE)
        return str(exc.strerror or exc)
    return None

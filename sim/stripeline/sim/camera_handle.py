"""The parent's handle on the camera process (camera_process.py): start it, read its ready line, stop or kill it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from stripeline.proto.errors import StripelineError

READY_TIMEOUT_S = 60.0      # s51's boot and the first render's imports on a loaded machine


class CameraProcessError(StripelineError):
    """The camera process did not start, or stopped; the message says what it printed."""


class CameraProcess:
    """The parent's handle: start the camera process, read its ready line, stop it and read its summary.
    `alive` says whether it still runs; `kill()` is the process dying (a fault the daemon must raise)."""

    def __init__(self, workdir, *, seed: int = 1, n_parts: int = 2000, speed_mm_s: float = 45.0, colour: bool = False,
                 wait_for_camera: bool = False, realtime: bool = True, nice: int | None = None) -> None:
        """`nice`: the camera process's nice value (an experiment: a station's camera is a device, never late;
        below 0 needs the privilege to raise priority). Its s51 inherits it."""
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "stripeline.sim.camera_process", "--workdir", str(self.workdir),
               "--seed", str(seed), "--parts", str(n_parts), "--speed", repr(float(speed_mm_s))]
        if colour:
            cmd.append("--colour")
        if wait_for_camera:
            cmd.append("--wait-for-camera")
        if not realtime:
            cmd.append("--fast")
        from .hil import _die_with_parent
        def start():
            _die_with_parent()
            # a Ctrl-C on the terminal is the daemon's: it stops the belt over the MCU's link and then stops this
            # process (which would otherwise vanish under the running daemon). Ignored, not a session of its own:
            # a session is its own scheduling group (autogroup), and the renderer ran half as fast in one
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            if nice is not None:
                os.setpriority(os.PRIO_PROCESS, 0, int(nice))
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, preexec_fn=start)
        self.summary: dict | None = None
        line = self._read_line(READY_TIMEOUT_S)
        try:
            self.info = json.loads(line)
        except ValueError:
            self.proc.kill()
            raise CameraProcessError(f"the camera process did not start: it printed {line[:300]!r} "
                                     f"(its error is above)") from None
        self.mcu_url = self.info["mcu_url"]
        self.laser_socket = self.info["laser_socket"]
        self.colour_socket = self.info["colour_socket"]
        self.pid = self.proc.pid

    def _read_line(self, timeout: float) -> str:
        out: list[str] = []
        reader = threading.Thread(target=lambda: out.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(timeout)
        if not out:
            self.proc.kill()
            raise CameraProcessError(f"the camera process said nothing within {timeout:g} s (s51 not starting?)")
        return out[0]

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=10)

    def stop(self, timeout: float = 30.0) -> dict | None:
        """Ask it to stop; its summary (None if it had died)."""
        if self.summary is not None or not self.alive:
            return self.summary
        try:
            self.proc.stdin.write("stop\n")
            self.proc.stdin.flush()
            line = self._read_line(timeout)
            self.summary = json.loads(line) if line else None
        except (OSError, ValueError, CameraProcessError):
            self.summary = None
        finally:
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        return self.summary

    def __enter__(self) -> "CameraProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

"""The simulated camera and conveyor in their own processes: firmware in s51 with the plant, the live renderers.

A real station's camera and MCU are outside the daemon's process; so is this rig's: the daemon opens the MCU's
pty by its path (`mcu.url`) and connects to the camera's stream socket (stripeline.edge.camera.stream), and
holds only its own work (issue 16: the renderer and the plant's lock-step no longer share its interpreter).

`python -m stripeline.sim.camera_process --workdir DIR [--seed N --parts N --speed MM_S --colour]` prints one JSON line when
ready ({"mcu_url", "laser_socket", "colour_socket", "pid"}), runs until its stdin says "stop" or closes (its parent
gone), then prints a JSON summary (the belt's log at each trigger, the plant's snapshot, frames rendered and lost,
its threads' CPU) and exits. camera_handle.CameraProcess is the parent's handle on it.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import threading
import time
from collections import deque
from pathlib import Path

# before numpy loads (as the `stripeline` command does, proto/cli.py): OpenBLAS's workers would spin on the core
# the daemon needs
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

BELT_LOG_KEEP = 200_000     # (time, belt mm) at the newest triggers: 80 min at the demo's 40 fps


def _render_worker(render, path: str, exposures, results, stop) -> None:
    """In a camera's own process: serve its stream socket, render each exposure and send it, in order."""
    from stripeline.edge.camera.stream import StreamWriter
    from .hil import _die_with_parent

    _die_with_parent()
    writer = StreamWriter(path)
    rendered = 0
    try:
        # the first exposures wait in the queue for the daemon to connect (a frame sent to nobody is lost)
        while not writer.wait_connected(0.1) and not stop.is_set():
            pass
        while not stop.is_set():
            try:
                index, belt_mm, t_us = exposures.get(timeout=0.1)
            except queue.Empty:
                continue
            writer.send(render(belt_mm), index, t_us)
            rendered += 1
    finally:
        results.put({"rendered": rendered, "sent": writer.sent, "unsent": writer.unsent,
                     "render_cpu_s": time.process_time()})
        writer.close(end=True)


class _Head:
    """One camera of the rig, in a process of its own (forked before the plant's threads start): the plant's pulses
    queue exposures (bounded: a camera that cannot keep up loses them, counted in `dropped`), its process renders
    them and sends them in order on its stream socket. Apart from the plant's lock-step, so the two do not share
    an interpreter: in one process the lock-step's 1 ms quanta waited for the renderer's hold on it, and both fell
    behind real time on a loaded machine."""

    def __init__(self, name: str, render, socket_path: Path, *, queue_size: int, block: bool) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("fork")     # (the scene and its renderer are inherited, not pickled)
        self.name, self.block = name, block
        self.path = str(socket_path)
        self.exposures = ctx.Queue(maxsize=queue_size)
        self._results = ctx.Queue()
        self._stop = ctx.Event()
        self.dropped = 0
        self.proc = ctx.Process(target=_render_worker, name=f"render-{name}", daemon=True,
                                args=(render, self.path, self.exposures, self._results, self._stop))
        self.proc.start()
        self._summary = None

    def trigger(self, index: int, belt_mm: float) -> None:
        item = (int(index), float(belt_mm), time.monotonic_ns() // 1000)
        try:
            if self.block:
                self.exposures.put(item, timeout=5.0)
            else:
                self.exposures.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        self._stop.set()
        try:
            self._summary = self._results.get(timeout=10)
        except queue.Empty:
            self._summary = None
        self.proc.join(timeout=10)
        if self.proc.is_alive():
            self.proc.kill()
        self.exposures.cancel_join_thread()     # what the plant queued last need not be flushed to a stopped camera

    def summary(self) -> dict:
        out = dict(self._summary or {"rendered": None, "sent": None, "unsent": None, "render_cpu_s": 0.0})
        out["dropped"] = self.dropped
        out["alive_to_the_end"] = self._summary is not None
        return out


class CameraRig:
    """In the camera process: the emulated MCU and plant, the laser camera and (with `colour`) the colour head's."""

    def __init__(self, scene, workdir: Path, *, realtime: bool = True, wait_for_camera: bool = False) -> None:
        from .hil import EmulatedMcu

        self.scene = scene
        workdir = Path(workdir)
        self.belt_log: deque = deque(maxlen=BELT_LOG_KEEP)
        self.laser = _Head("laser", lambda mm: scene.render(mm), workdir / "laser.sock", queue_size=32,
                           block=wait_for_camera)
        self.colour = (_Head("colour", lambda mm: scene.render_colour(mm), workdir / "colour.sock", queue_size=4,
                             block=wait_for_camera) if scene.colour else None)

        def on_trigger(k, count, belt_mm):
            self.belt_log.append((time.monotonic(), belt_mm))
            self.laser.trigger(k, belt_mm)

        on_capture = None
        if self.colour is not None:
            on_capture = lambda rec: self.colour.trigger(self.mcu.plant.pulses["capture"], rec.belt_mm)  # noqa: E731
        self.mcu = EmulatedMcu(scene.scenario, realtime=realtime, on_trigger=on_trigger, on_capture=on_capture)
        self.mcu.start()

    def ready(self) -> dict:
        return {"mcu_url": self.mcu.url, "laser_socket": self.laser.path,
                "colour_socket": self.colour.path if self.colour else None, "pid": os.getpid(),
                "render_pids": [h.proc.pid for h in (self.laser, self.colour) if h is not None]}

    def close(self) -> dict:
        """Stop the plant first (no more exposures), then the cameras (each ends its stream cleanly)."""
        snap = self.mcu.snapshot()
        self.mcu.stop()
        self.laser.close()
        heads = {"laser": self.laser.summary()}
        if self.colour is not None:
            self.colour.close()
            heads["colour"] = self.colour.summary()
        lock_step = [t for t in threading.enumerate() if t.name == "hil-lockstep"]
        return {"belt_log": list(self.belt_log), "belt_log_lost": max(0, snap["triggers"] - len(self.belt_log)),
                "snapshot": {k: v for k, v in snap.items() if k != "parts"}, "heads": heads,
                "process_cpu_s": time.process_time(), "lock_step_alive": bool(lock_step)}


def main(argv=None) -> int:
    from stripeline.proto.argtypes import finite_float, int_range

    from .demo import DemoGeometry, DemoScene

    ap = argparse.ArgumentParser(prog="python -m stripeline.sim.camera_process", description=__doc__.split("\n")[0])
    ap.add_argument("--workdir", required=True, help="where its sockets go")
    ap.add_argument("--seed", type=int_range(0, 2**32 - 1), default=1)
    ap.add_argument("--parts", type=int_range(1, 1_000_000), default=2000, help="parts in the scene")
    ap.add_argument("--speed", type=finite_float(1.0, 200.0, "mm/s"), default=DemoGeometry.speed_mm_s)
    ap.add_argument("--colour", action="store_true", help="the colour head's camera too")
    ap.add_argument("--wait-for-camera", action="store_true", help="the plant waits for the renderer (no drops)")
    ap.add_argument("--fast", action="store_true", help="simulated time as fast as s51 runs (not the wall clock)")
    args = ap.parse_args(argv)
    scene = DemoScene(n_parts=args.parts, seed=args.seed, geometry=DemoGeometry(speed_mm_s=args.speed), colour=args.colour)
    rig = CameraRig(scene, Path(args.workdir), realtime=not args.fast, wait_for_camera=args.wait_for_camera)
    print(json.dumps(rig.ready()), flush=True)
    try:
        for line in sys.stdin:          # "stop", or EOF: the parent is gone
            if line.strip() == "stop":
                break
    except KeyboardInterrupt:
        pass
    print(json.dumps(rig.close()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

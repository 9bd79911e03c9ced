"""Station figures: parts per minute handled, latency from a part leaving the laser to its result on Zenoh,
and CPU use of the daemon's own threads (one core: cv2.setNumThreads(1)).

1. capacity: a rendered recording replayed as fast as possible through the whole edge (pipeline, store,
   Zenoh with a subscriber): the most parts per minute one core of processing handles.
2. live: the demo station in real time (firmware in s51, plant, live renderer, daemon, Zenoh subscriber)
   for --live-s seconds: parts per minute at the demo's rate, latency from the part's tail crossing the
   laser line (plant truth) to its `part` sample arriving at a subscriber, and CPU per thread group.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stripeline.edge.daemon.config import StationConfig  # noqa: E402
from stripeline.edge.daemon.station import Station  # noqa: E402
from stripeline.proto.session import close_session, open_session  # noqa: E402

TOKEN = "bench-token-0123456789"
TICK = os.sysconf("SC_CLK_TCK")


def thread_cpu() -> dict[str, float]:
    """CPU seconds per live thread of this process, by thread name (Linux /proc)."""
    by_id = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[str, float] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        cpu = (int(fields[11]) + int(fields[12])) / TICK
        name = by_id.get(int(tid), "native")
        out[name] = out.get(name, 0.0) + cpu
    return out


def group_cpu(cpu: dict[str, float]) -> dict[str, float]:
    groups = {"daemon processing": 0.0, "camera (renderer, capture thread)": 0.0, "publisher/zenoh-python": 0.0,
              "MCU link": 0.0, "plant lock-step": 0.0, "other (native: zenoh runtime, main)": 0.0}
    for name, sec in cpu.items():
        if name == "edge-process":
            groups["daemon processing"] += sec
        elif name == "edge-capture":
            groups["camera (renderer, capture thread)"] += sec
        elif name.startswith("pub-"):
            groups["publisher/zenoh-python"] += sec
        elif name.startswith(("mcu", "link")):
            groups["MCU link"] += sec
        elif name.startswith("hil"):
            groups["plant lock-step"] += sec
        else:
            groups["other (native: zenoh runtime, main)"] += sec
    return groups


def diff(after: dict, before: dict) -> dict:
    return {k: after.get(k, 0.0) - before.get(k, 0.0) for k in after}


def capacity(n_parts: int, port: int) -> None:
    from stripeline.sim.laser_parts import PartSpec
    from stripeline.sim.laser_scene import BeltMotion, paper_calibration, write_scan

    rng = np.random.default_rng(3)
    parts, y = [], 30.0
    for i in range(n_parts):
        slope = [0.0, 12.0, 30.0][i % 3]
        parts.append(PartSpec("cylinder", x_mm=float(rng.uniform(-8, 8)), y_mm=y + 18, radius_mm=18.0,
                              height_mm=22.0, slope_deg=slope, slope_dir_deg=float(rng.uniform(0, 360))))
        y += 36 + 25
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        truth = write_scan(tmp / "scan", paper_calibration(), parts, BeltMotion(speed_mm_s=20.0, wobble=0.3))
        frames = len(list((tmp / "scan" / "frames").iterdir()))
        print(f"capacity: rendered {frames} frames 752x480 of {n_parts} parts in {time.perf_counter() - t:.0f} s")
        cfg = StationConfig.from_dict({
            "station": "bench1", "calibration": str(tmp / "scan" / "calibration.json"), "store": str(tmp / "p.sqlite"),
            "camera": {"source": "recording", "path": str(tmp / "scan"), "pace": "fast"},
            "processing": {"queue_frames": 100000},
            "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "token": TOKEN}})
        host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        got = []
        sub = host.declare_subscriber("stripeline/bench1/part", lambda s: got.append(time.monotonic()))
        try:
            time.sleep(1.0)
            before = thread_cpu()
            t0 = time.monotonic()
            with Station(cfg) as st:
                st.daemon.finished.wait(3600)
                end = time.monotonic()
                while len(got) < st.daemon.counters.parts and time.monotonic() < end + 10:
                    time.sleep(0.01)
                cpu = group_cpu(diff(thread_cpu(), before))
                c = st.daemon.counters
            wall = end - t0
            classes_ok = sum(1 for r, p in zip(st.daemon.results, truth["parts"]) if r.record["class"] == p["class"])
            print(f"capacity: {c.parts} parts ({classes_ok} right class) from {c.frames_processed} frames in {wall:.1f} s "
                  f"= {c.frames_processed / wall:.0f} frames/s, {c.parts / wall * 60:.0f} parts/min on one processing core")
            print(f"capacity: processing-thread CPU bound: {c.frames_processed / max(c.cpu_processing_s, 1e-9):.0f} frames/s, "
                  f"{c.parts / max(c.cpu_processing_s, 1e-9) * 60:.0f} parts/min of one core at this part spacing "
                  f"({c.frames_processed / max(c.parts, 1):.0f} frames per part); max latency frame->stored "
                  f"{c.max_latency_ms:.0f} ms")
            print(f"capacity: daemon processing thread CPU {c.cpu_processing_s:.1f} s "
                  f"({c.cpu_processing_s / max(c.frames_processed, 1) * 1e3:.2f} ms/frame, {c.cpu_processing_s / wall * 100:.0f} % "
                  f"of the wall time), frame reading (PNG decode) {c.cpu_capture_s:.1f} s, "
                  f"publisher threads {cpu['publisher/zenoh-python']:.2f} s")
        finally:
            sub.undeclare()
            close_session(host)


def live(seconds: float, port: int) -> None:
    from stripeline.sim.demo import DemoRun, DemoScene

    scene = DemoScene(seed=5)
    got: dict[int, tuple[float, dict]] = {}
    belt_log: list[tuple[float, float]] = []
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    sub = host.declare_subscriber("stripeline/demo1/part",
                                  lambda s: got.setdefault(len(got), (time.monotonic(), json.loads(s.payload.to_string()))))
    try:
        with tempfile.TemporaryDirectory() as tmp, DemoRun(scene, Path(tmp), realtime=True,
                                                           listen=[f"tcp/127.0.0.1:{port}"]) as demo:
            original = demo.mcu.on_trigger
            demo.mcu.on_trigger = lambda k, count, belt_mm: (belt_log.append((time.monotonic(), belt_mm)),
                                                              original(k, count, belt_mm))
            before = thread_cpu()
            t0 = time.monotonic()
            time.sleep(seconds)
            cpu = group_cpu(diff(thread_cpu(), before))
            wall = time.monotonic() - t0
            c = demo.station.daemon.counters
            snap = demo.mcu.snapshot()
        t_log = np.array([t for t, _ in belt_log])
        x_log = np.array([x for _, x in belt_log])
        latencies, right = [], 0
        for t_recv, rec in got.values():
            # which plant part: the one whose centre crossed the laser at the record's centre count
            travel = rec["centre_count"] / scene.counts_per_mm
            i = int(np.argmin([abs(s.y_mm - travel) for s in scene.specs]))
            right += rec["class"] == scene.truth[i]["class"]
            tail_travel = scene.specs[i].y_mm + scene.scenario.parts[i].length_mm / 2
            if x_log.size and x_log[0] <= tail_travel <= x_log[-1]:
                t_tail = float(np.interp(tail_travel, x_log, t_log))
                latencies.append((t_recv - t_tail) * 1e3)
        lat = np.array(latencies)
        load = os.getloadavg()[0]
        print(f"live: machine load average {load:.1f} on {os.cpu_count()} cores during the run")
        print(f"live: {len(got)} parts in {wall:.0f} s = {len(got) / wall * 60:.1f} parts/min at "
              f"{snap['speed_mm_s']:.0f} mm/s ({right} right class); frames {c.frames_captured}, dropped "
              f"{c.dropped_capture}/{c.dropped_processing}, rejects {c.rejects_scheduled}, late {c.rejects_late}")
        if lat.size:
            print(f"live: latency part tail leaves the laser line -> part on Zenoh: median {np.median(lat):.0f} ms, "
                  f"p95 {np.percentile(lat, 95):.0f} ms, max {lat.max():.0f} ms (window padding, two clear profiles, "
                  f"trigger reports over the emulated UART, cut, store, Zenoh); daemon frame->stored max "
                  f"{c.max_latency_ms:.0f} ms")
        print(f"live: daemon processing thread {c.cpu_processing_s / wall * 100:.1f} % of one core; "
              f"MCU link {cpu['MCU link'] / wall * 100:.1f} %, publisher {cpu['publisher/zenoh-python'] / wall * 100:.1f} %; "
              f"simulation: renderer {c.cpu_capture_s / wall * 100:.1f} %, "
              f"plant lock-step {cpu['plant lock-step'] / wall * 100:.1f} % (s51 is a separate process)")
    finally:
        sub.undeclare()
        close_session(host)


def main() -> int:
    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--parts", type=int, default=9, help="parts in the capacity recording")
    ap.add_argument("--live-s", type=float, default=60.0, help="seconds of the live demo run")
    ap.add_argument("--skip-live", action="store_true")
    ap.add_argument("--skip-capacity", action="store_true")
    args = ap.parse_args()
    if not args.skip_capacity:
        capacity(args.parts, 17490)
    if not args.skip_live:
        live(args.live_s, 17491)
    return 0


if __name__ == "__main__":
    sys.exit(main())

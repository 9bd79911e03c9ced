"""Station figures: parts per minute handled, latency from a part leaving the laser to its result on Zenoh,
and CPU use of the daemon's own threads (one core: cv2.setNumThreads(1)).

1. capacity: a rendered recording replayed as fast as possible through the whole edge (pipeline, store,
   Zenoh with a subscriber): the most parts per minute one core of processing handles.
2. live: the demo station in real time (firmware in s51, plant, live renderer, daemon, Zenoh subscriber)
   for --live-s seconds: parts per minute at the demo's rate, latency from the part's tail crossing the
   laser line (plant truth) to its `part` sample arriving at a subscriber, and CPU per thread group; with
   each part's latency split stage by stage (Probe: wall time, and the processing thread's CPU time where
   the stage runs on it). Twice: "live split" with the camera (renderer, a process of its own) and the MCU (s51,
   the plant's lock-step) outside the daemon's process (sim/camera_process.py), reaching the daemon through the
   MCU's pty and the camera's stream socket as a real station's do: the budget applies to this one; "live
   in-process" with the simulation in the daemon's process (sharing its interpreter: the old figure, beside it).
3. alone: the daemon without the simulation in its process: the demo rig's parts rendered beforehand into a
   recording, replayed at its own pace (no MCU: the laser's outlines alone), latency split the same way.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

# as the `stripeline` command does before numpy loads (proto/cli.py): one BLAS thread. OpenBLAS's workers spinning
# on the second core made the cut take 2-3x the CPU and the wall time (load 8: 35 -> 15 ms CPU, 125 -> 52 ms wall)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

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


CAMERA_FPS = 81.0            # the camera the issue names (752x480 at 81 fps)
CAPACITY_BUDGET = 10.0       # frames/s on one core end to end, in camera rates


def _run_station(cfg, port: int, source=None) -> dict:
    """One replay through the whole edge (pipeline, store, Zenoh with a subscriber): its figures."""
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    got = []
    sub = host.declare_subscriber(f"stripeline/{cfg.station}/part", lambda s: got.append(time.monotonic()))
    try:
        time.sleep(1.0)
        before = thread_cpu()
        t0 = time.monotonic()
        with Station(cfg, source=source) as st:
            st.daemon.finished.wait(3600)
            end = time.monotonic()
            while len(got) < st.daemon.counters.parts and time.monotonic() < end + 10:
                time.sleep(0.01)
            cpu = group_cpu(diff(thread_cpu(), before))
            c = st.daemon.counters
            results = list(st.daemon.results)
        wall = end - t0
        return {"wall": wall, "c": c, "cpu": cpu, "results": results, "published": len(got)}
    finally:
        sub.undeclare()
        close_session(host)


def capacity(n_parts: int, port: int) -> None:
    """Frames/s through the whole edge on one core, from a recording in PNG (the first format), in per-frame .npy
    (raw arrays), in one frames.npy stack (memory-mapped, zero-copy) and from memory (no reading at all), in the
    same run."""
    from stripeline.edge.camera.memory import MemorySource
    from stripeline.edge.recording import Recording, RecordingWriter
    from stripeline.sim.laser_parts import PartSpec
    from stripeline.sim.laser_scene import BeltMotion, paper_calibration, scan_frames

    rng = np.random.default_rng(3)
    parts, y = [], 30.0
    for i in range(n_parts):
        slope = [0.0, 12.0, 30.0][i % 3]
        parts.append(PartSpec("cylinder", x_mm=float(rng.uniform(-8, 8)), y_mm=y + 18, radius_mm=18.0,
                              height_mm=22.0, slope_deg=slope, slope_dir_deg=float(rng.uniform(0, 360))))
        y += 36 + 25
    calib = paper_calibration()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        with RecordingWriter(tmp / "png", calibration=calib, meta={"laser_channel": "red"}) as png, \
                RecordingWriter(tmp / "npy", calibration=calib, meta={"laser_channel": "red"}, frame_format="npy") as npy, \
                RecordingWriter(tmp / "stack", calibration=calib, meta={"laser_channel": "red"},
                                frame_format="stack") as stack:
            for t_us, encoder, frame, _ in scan_frames(calib, parts, BeltMotion(speed_mm_s=40.0, wobble=0.3)):
                png.write(frame, t_us, encoder)
                npy.write(frame, t_us, encoder)
                stack.write(frame, t_us, encoder)
        frames = len(Recording(tmp / "npy"))
        print(f"capacity: rendered {frames} frames 752x480 of {n_parts} parts in {time.perf_counter() - t:.0f} s "
              f"(camera: {CAMERA_FPS:.0f} fps; budget >= {CAPACITY_BUDGET:.0f}x = {CAMERA_FPS * CAPACITY_BUDGET:.0f} frames/s)")
        print(f"capacity: machine load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; baseline in this run: "
              f"plain numpy CoG {_cog_rate():,.0f} profiles/s at 752x480 per CPU s (the issue's slow board: 604-880)")
        rec = Recording(tmp / "npy")
        memory = [(image, r.t_us, r.encoder) for r, image in rec.iter_frames()]
        for run, (name, source) in enumerate((("PNG recording (first format)", "png"), ("per-frame .npy recording", "npy"),
                             ("frames.npy stack recording", "stack"), ("frames in memory", memory))):
            path = tmp / (source if isinstance(source, str) else "npy")
            cfg = StationConfig.from_dict({
                "station": "bench1", "calibration": str(path / "calibration.json"),
                "store": str(tmp / f"run{run}.sqlite"),
                "camera": {"source": "recording", "path": str(path), "pace": "fast"},
                "processing": {"queue_frames": 100000},
                "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "token": TOKEN}})
            r = _run_station(cfg, port, None if isinstance(source, str) else MemorySource(source))
            c, wall = r["c"], r["wall"]
            fps = c.frames_processed / wall
            bound = c.frames_processed / max(c.cpu_processing_s + c.cpu_capture_s, 1e-9)
            print(f"capacity, {name}: {c.parts} parts, {c.frames_processed} frames in {wall:.1f} s = {fps:.0f} frames/s "
                  f"wall ({fps / CAMERA_FPS:.1f}x the camera); one core for reading + processing: {bound:.0f} frames/s "
                  f"({bound / CAMERA_FPS:.1f}x) [budget {CAPACITY_BUDGET:.0f}x: {'met' if bound / CAMERA_FPS >= CAPACITY_BUDGET else 'MISSED'}]; "
                  f"processing {c.cpu_processing_s / max(c.frames_processed, 1) * 1e3:.2f} ms/frame, reading "
                  f"{c.cpu_capture_s / max(c.frames_processed, 1) * 1e3:.2f} ms/frame")
            del r


def _cog_rate(seconds: float = 1.0) -> float:
    """The plain numpy CoG's profiles per CPU second on a 752x480 frame: the machine's pace, beside the figures."""
    from stripeline.edge.laser.cli import numpy_cog

    frame = np.random.default_rng(0).integers(0, 60, (480, 752), dtype=np.uint8)
    done, t0 = 0, time.process_time()
    while time.process_time() - t0 < seconds:
        numpy_cog(frame)
        done += 1
    return done / (time.process_time() - t0)


def now() -> float:
    return time.monotonic()


class Probe:
    """Timestamps along one part's chain (bench-side wrappers on a running station; the daemon is not changed):
    its closing frame's exposure -> rendered (taken by the capture thread) -> its trigger report at the daemon
    -> paired -> profile -> outline closed -> cut -> reject scheduled -> stored -> published (after the store
    marks it delivered, so the subscriber may have it first)."""


    def __init__(self, st: Station) -> None:
        self.report: dict[int, float] = {}      # MCU trigger number -> when its report reached the daemon
        self.parts: dict[tuple, dict] = {}      # (encoder_start, encoder_end) -> stage times of its closing frame
        self.local = threading.local()
        d = st.daemon
        self.daemon = d
        self._wrap(d, "on_trigger", before=lambda number, encoder: self.report.__setitem__(number, now()))
        proc = d.processor
        orig_process = proc._process

        def process(frame, encoder):
            self.local.cur = {"index": frame.index, "t_us": frame.t_us, "received": frame.received_us / 1e6,
                              "paired": now(), "cpu:paired": time.thread_time()}
            return orig_process(frame, encoder)
        proc._process = process
        self._wrap(st.pipeline, "add_frame", after=lambda r, *a: self._mark("profile"))
        orig_advance = d.windows.advance

        def advance(encoder, profile):
            out = orig_advance(encoder, profile)
            if out:
                cur = dict(getattr(self.local, "cur", {}), closed=now())
                cur["cpu:closed"] = time.thread_time()
                for w in out:
                    self.parts[(w.start, w.end)] = cur
                self.local.part = cur
            return out
        d.windows.advance = advance
        self._wrap(st.pipeline, "cut", after=lambda r, *a: self._part("cut"))
        self._wrap(d.finisher, "_reject", after=lambda r, *a: self._part("reject"))
        self._wrap(st.store, "add", after=lambda r, *a, **k: self._stored(r))
        orig_send = st.publisher._send

        def send(part):
            orig_send(part)
            key = (part.record.get("encoder_start"), part.record.get("encoder_end"))
            if key in self.parts:
                self.parts[key]["published"] = now()
        st.publisher._send = send

    def _wrap(self, obj, name, before=None, after=None):
        orig = getattr(obj, name)

        def wrapped(*a, **k):
            if before:
                before(*a, **k)
            r = orig(*a, **k)
            if after:
                after(r, *a, **k)
            return r
        setattr(obj, name, wrapped)

    def _mark(self, stage):
        cur = getattr(self.local, "cur", None)
        if cur is not None:
            cur[stage], cur["cpu:" + stage] = now(), time.thread_time()

    def _part(self, stage):
        cur = getattr(self.local, "part", None)
        if cur is not None and stage not in cur:
            cur[stage], cur["cpu:" + stage] = now(), time.thread_time()

    def _stored(self, stored):
        key = (stored.record.get("encoder_start"), stored.record.get("encoder_end"))
        if key in self.parts:
            self.parts[key]["stored"] = now()
            self.parts[key]["cpu:stored"] = time.thread_time()    # (store.add runs on the processing thread)


# stages of the breakdown: (from, to) marks of the Probe, in the order of the chain
BREAKDOWN = {
    "tail leaves the laser -> closing frame exposed (belt to it)": ("tail", "exposed"),
    "exposed -> rendered (renderer in the capture thread)": ("exposed", "received"),
    "exposed -> its trigger report at the daemon (emulated UART)": ("exposed", "report"),
    "rendered -> paired, processing begins": ("received", "paired"),
    "paired -> profile": ("paired", "profile"),
    "profile -> outline closed": ("profile", "closed"),
    "closed -> cut done (map, segment, measure, classify)": ("closed", "cut"),
    "cut -> reject scheduled": ("cut", "reject"),      # a failing part's: a command answered by the MCU
    "reject -> stored": ("reject", "stored"),
    "stored -> published": ("stored", "published"),
    "published -> subscriber": ("published", "received_sub"),
    "tail -> subscriber (the whole)": ("tail", "received_sub"),
}
LATENCY_P95_BUDGET_MS = 50.0     # tail leaves the laser line -> part on Zenoh, at 45 mm/s (issue 16)


def verdict(p95: float) -> str:
    """The latency budget's bracket: met with how much to spare, or missed by how much."""
    gap = LATENCY_P95_BUDGET_MS - p95
    return (f"[budget p95 <= {LATENCY_P95_BUDGET_MS:.0f} ms: " +
            (f"met, {gap:.0f} ms to spare]" if gap >= 0 else f"MISSED by {-gap:.0f} ms]"))


def why_missed(section: str, stages: dict, p95: float) -> None:
    """When the budget is missed, the stages with the largest p95 (where the time went), largest first."""
    if p95 <= LATENCY_P95_BUDGET_MS or not stages:
        return
    top = sorted(((float(np.percentile([w for w, _ in v], 95)), k.strip()) for k, v in stages.items()
                  if not k.startswith("  of it") and "(the whole)" not in k), reverse=True)[:3]
    print(f"{section}: missed by {p95 - LATENCY_P95_BUDGET_MS:.0f} ms; the largest stages at their p95: "
          + "; ".join(f"{name} {value:.1f} ms" for value, name in top))


DEMO_TRIGGER_INTERVAL = 6        # the demo's camera: a frame every 6 counts (40 fps at 45 mm/s: its renderer's cost)
# The live runs' default: paper 001's 81 fps camera, the one the budget is for (a frame every 3 counts at 45 mm/s;
# the split renderer keeps up with it on ~40 % of a core, no frame lost). --trigger-interval 6 for the demo's.
BUDGET_TRIGGER_INTERVAL = 3


def add_stages(stages: dict, marks: dict, decision: str | None = None) -> None:
    """One part's stages (wall ms, and the processing thread's CPU ms where both ends are on it). A failing
    part's reject is a command to the MCU, answered over the UART before the part is stored: its own line."""
    for name, (a, b) in BREAKDOWN.items():
        if a in marks and b in marks:
            cpu = marks.get("cpu:" + b, np.nan) - marks.get("cpu:" + a, np.nan)
            stages[name].append(((marks[b] - marks[a]) * 1e3, cpu * 1e3))
            if b == "reject":
                key = f"  of it: {'failing' if decision != 'pass' else 'passing'} parts"
                stages[key].append(stages[name][-1])


def print_stages(section: str, stages: dict) -> None:
    if not stages:
        return
    print(f"{section}: where the time goes, per part, from its closing frame (wall ms median / p95 / max; "
          f"CPU ms of the processing thread median / max, where the stage is on it):")
    subs = [k for k in stages if k.startswith("  of it")]
    order = [k for k in stages if k not in subs]
    if subs and "cut -> reject scheduled" in order:
        at = order.index("cut -> reject scheduled") + 1
        order[at:at] = sorted(subs)
    for name in order:
        values = stages[name]
        wall, cpu = np.array([w for w, _ in values]), np.array([c for _, c in values])
        line = f"{section}:   {name:<58s} {np.median(wall):6.1f} {np.percentile(wall, 95):6.1f} {wall.max():6.1f}"
        if np.isfinite(cpu).all():
            line += f"   CPU {np.median(cpu):5.1f} {cpu.max():5.1f}"
        print(line)


def live(seconds: float, port: int, speed_mm_s: float = 45.0, *, split: bool = True,
         trigger_interval: int = DEMO_TRIGGER_INTERVAL, camera_nice: int | None = None,
         processing_nice: int = 0) -> dict | None:
    """`split`: the camera (renderer) and the MCU (s51 with the plant's lock-step) in their own process, talking
    to the daemon over the MCU's pty and the camera's stream socket, as a real station's are (the budget's case);
    else all in the daemon's process (the old figure: the renderer and the plant share the daemon's GIL)."""
    import tomllib

    from stripeline.sim.demo import DemoGeometry, DemoRun, DemoScene

    section = "live split" if split else "live in-process"
    scene = DemoScene(seed=5, geometry=DemoGeometry(speed_mm_s=speed_mm_s, trigger_interval=trigger_interval))
    fps = speed_mm_s * scene.counts_per_mm / trigger_interval
    section += f" {fps:.0f} fps" + (f" camera nice {camera_nice}" if split and camera_nice is not None else "")
    section += f" processing nice {processing_nice}" if processing_nice else ""
    example = tomllib.loads((Path(__file__).resolve().parents[1] / "examples" / "station.toml").read_text())
    diverters = {"demo": scene.reject_offset / scene.counts_per_mm,
                 "examples/station.toml": example["mcu"]["reject_offset"] / scene.counts_per_mm}
    got: dict[int, tuple[float, dict]] = {}
    belt_log: list[tuple[float, float]] = []
    host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    sub = host.declare_subscriber("stripeline/demo1/part",
                                  lambda s: got.setdefault(len(got), (time.monotonic(), json.loads(s.payload.to_string()))))
    try:
        with tempfile.TemporaryDirectory() as tmp:
            with DemoRun(scene, Path(tmp), realtime=True, listen=[f"tcp/127.0.0.1:{port}"],
                         camera_process=split, camera_nice=camera_nice if split else None,
                         processing_nice=processing_nice) as demo:
                probe = Probe(demo.station)
                if not split:
                    original = demo.mcu.on_trigger
                    demo.mcu.on_trigger = lambda k, count, belt_mm: (belt_log.append((time.monotonic(), belt_mm)),
                                                                      original(k, count, belt_mm))
                before = thread_cpu()
                t0 = time.monotonic()
                time.sleep(seconds)
                cpu = group_cpu(diff(thread_cpu(), before))
                wall = time.monotonic() - t0
                c = demo.station.daemon.counters
                snap = demo.mcu.snapshot() if not split else None
                in_daemon = [r.latency_ms for r in demo.station.daemon.results if r.latency_ms > 0]
            if split:
                summary = demo.camera_summary or {}
                belt_log = [tuple(x) for x in summary.get("belt_log", [])]
                camera = summary.get("heads", {}).get("laser", {})
                cpu["camera process: renderer"] = camera.get("render_cpu_s", 0.0)
                cpu["camera process: plant lock-step, rest"] = summary.get("process_cpu_s", 0.0)   # (renderers apart)
        t_log = np.array([t for t, _ in belt_log])
        x_log = np.array([x for _, x in belt_log])
        latencies, right, slack, past_tail = [], 0, [], []
        stages = collections.defaultdict(list)
        for t_recv, rec in got.values():
            # which plant part: the one whose centre crossed the laser at the record's centre count
            travel = rec["centre_count"] / scene.counts_per_mm
            i = int(np.argmin([abs(s.y_mm - travel) for s in scene.specs]))
            right += rec["class"] == scene.truth[i]["class"]
            tail_travel = scene.specs[i].y_mm + scene.scenario.parts[i].length_mm / 2
            if x_log.size and x_log[0] <= tail_travel <= x_log[-1]:
                t_tail = float(np.interp(tail_travel, x_log, t_log))
                latencies.append((t_recv - t_tail) * 1e3)
                marks = probe.parts.get((rec.get("encoder_start"), rec.get("encoder_end")))
                if marks is not None and "t_us" in marks:
                    marks = dict(marks, tail=t_tail, exposed=marks["t_us"] / 1e6, received_sub=t_recv)
                    number = marks["index"] + (probe.daemon.counts.triggers._offset or 0)
                    if number in probe.report:
                        marks["report"] = probe.report[number]
                    add_stages(stages, marks, rec.get("decision"))
            if x_log.size and t_log[0] <= t_recv <= t_log[-1]:
                # belt still to run, when the result arrived, before this part's centre is at the diverter
                past_laser = float(np.interp(t_recv, t_log, x_log)) - scene.specs[i].y_mm
                slack.append(past_laser)
                past_tail.append(past_laser + scene.specs[i].y_mm - tail_travel)
        lat = np.array(latencies)
        # the belt's real mean speed (the demo's duty is open loop: the firmware's PWM makes it faster than asked)
        speed = float((x_log[-1] - x_log[0]) / (t_log[-1] - t_log[0])) if x_log.size > 1 else speed_mm_s
        load = os.getloadavg()[0]
        print(f"{section}: machine load average {load:.1f} on {os.cpu_count()} cores during the run; baseline now: plain numpy "
              f"CoG {_cog_rate():,.0f} profiles/s at 752x480 per CPU s")
        print(f"{section}: {len(got)} parts in {wall:.0f} s = {len(got) / wall * 60:.1f} parts/min at "
              f"{speed:.0f} mm/s ({right} right class); frames {c.frames_captured}, dropped "
              f"{c.dropped_capture}/{c.dropped_processing}, rejects {c.rejects_scheduled}, late {c.rejects_late}")
        if lat.size:
            p95 = np.percentile(lat, 95)
            print(f"{section}: latency part tail leaves the laser line -> part on Zenoh at {speed:.0f} mm/s (asked "
                  f"{speed_mm_s:.0f}): median "
                  f"{np.median(lat):.0f} ms, p95 {p95:.0f} ms, max {lat.max():.0f} ms {verdict(p95)} (the first "
                  f"clear profile at the tail, its trigger report over the emulated UART, cut, store, Zenoh; "
                  f"{'camera and MCU in their own process' if split else 'renderer and plant in the daemon process'}); "
                  f"daemon frame->stored max {c.max_latency_ms:.0f} ms")
            if in_daemon:
                print(f"{section}: of which in the daemon (the closing frame taken -> part cut, measured, stored): median "
                      f"{np.median(in_daemon):.0f} ms, p95 {np.percentile(in_daemon, 95):.0f} ms; the rest is the belt "
                      f"to the next profile, rendering it, and its trigger report over the emulated UART")
        print_stages(section, stages)
        if lat.size:
            why_missed(section, stages, float(np.percentile(lat, 95)))
        if past_tail:
            print(f"{section}: the same in belt travel (what the reject needs; free of the sim's lag behind real time): "
                  f"the result arrives a median {np.median(past_tail):.1f} mm, p95 {np.percentile(past_tail, 95):.1f} mm "
                  f"past the part's tail (budget: 50 ms at 45 mm/s = 2.2 mm)")
        if slack:
            worst = max(slack)
            for name, distance in diverters.items():
                print(f"{section}: reject slack at the {name} diverter ({distance:.0f} mm past the laser): at least "
                      f"{distance - worst:.0f} mm = {(distance - worst) / speed:.2f} s of belt between the "
                      f"result and the part's centre reaching it (worst part)")
        if split:
            print(f"{section}: daemon process: processing thread {c.cpu_processing_s / wall * 100:.1f} % of one core, "
                  f"capture thread (reading the stream) {c.cpu_capture_s / wall * 100:.1f} %, MCU link "
                  f"{cpu['MCU link'] / wall * 100:.1f} %, publisher {cpu['publisher/zenoh-python'] / wall * 100:.1f} %; "
                  f"camera processes (pid {demo.camera.pid} and its renderer's): renderer {cpu['camera process: renderer'] / wall * 100:.1f} %, "
                  f"plant lock-step and the rest {cpu['camera process: plant lock-step, rest'] / wall * 100:.1f} % "
                  f"(s51 its own process); camera frames lost {camera.get('dropped', 0)} rendering, "
                  f"{demo.source.dropped} on the stream")
        else:
            print(f"{section}: daemon processing thread {c.cpu_processing_s / wall * 100:.1f} % of one core; "
                  f"MCU link {cpu['MCU link'] / wall * 100:.1f} %, publisher {cpu['publisher/zenoh-python'] / wall * 100:.1f} %; "
                  f"simulation: renderer {c.cpu_capture_s / wall * 100:.1f} %, "
                  f"plant lock-step {cpu['plant lock-step'] / wall * 100:.1f} % (s51 is a separate process)")
        return {"median": float(np.median(lat)), "p95": float(np.percentile(lat, 95)), "parts": int(lat.size),
                "load": load} if lat.size else None
    finally:
        sub.undeclare()
        close_session(host)


def alone(n_parts: int, port: int, speed_mm_s: float = 45.0, trigger_interval: int = DEMO_TRIGGER_INTERVAL,
          processing_nice: int = 0) -> None:
    """The daemon alone: the demo rig's parts rendered beforehand into a recording (a frame every
    `trigger_interval` counts), replayed at its own pace through the whole edge (pipeline, store, Zenoh with a
    subscriber), no renderer, plant or MCU link in the process. The latency is the belt from the part's tail
    to its closing frame's exposure (the recording's clock) plus that frame taken -> the part at a subscriber."""
    import random

    from stripeline.edge.recording import RecordingWriter
    from stripeline.sim.demo import DemoGeometry, random_parts
    from stripeline.sim.laser_parts import PartSpec
    from stripeline.sim.laser_scene import BeltMotion, paper_calibration, scan_frames

    g = DemoGeometry()
    cpm = 500 / (np.pi * 30.0)              # the demo plant's counts per mm
    calib = paper_calibration(image_size=g.image_size, mm_per_px=g.mm_per_px, mm_per_count=1.0 / cpm)
    rng = random.Random(11)
    parts, y = [], 30.0
    for spec in random_parts(n_parts, rng):
        part = PartSpec(y_mm=0.0, **spec)
        half = (part.bounds()[3] - part.bounds()[2]) / 2
        parts.append(PartSpec(y_mm=y + half, **spec))
        y += 2 * half + rng.uniform(*g.gap_mm)
    start = 10_000
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        log = []
        with RecordingWriter(tmp / "rec", calibration=calib, meta={"laser_channel": "red"}, frame_format="stack") as rec:
            fps = speed_mm_s * cpm / trigger_interval
            for t_us, encoder, frame, _ in scan_frames(calib, parts, BeltMotion(speed_mm_s=speed_mm_s, wobble=0.0),
                                                       fps=fps, start_count=start):
                rec.write(frame, t_us, encoder)
                log.append((t_us, encoder))
        print(f"alone: rendered {len(log)} frames {g.image_size[0]}x{g.image_size[1]} of {n_parts} parts at "
              f"{fps:.1f} fps in {time.perf_counter() - t0:.0f} s; replaying them at their pace")
        cfg = StationConfig.from_dict({
            "station": "alone1", "calibration": str(tmp / "rec" / "calibration.json"), "store": str(tmp / "s.sqlite"),
            "camera": {"source": "recording", "path": str(tmp / "rec"), "pace": "realtime"},
            "processing": {"nice": processing_nice},
            "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "token": TOKEN}})
        host = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        got = []
        sub = host.declare_subscriber("stripeline/alone1/part",
                                      lambda smp: got.append((time.monotonic(), json.loads(smp.payload.to_string()))))
        try:
            time.sleep(1.0)
            with Station(cfg) as st:
                probe = Probe(st)
                st.daemon.finished.wait(3600)
                end = time.monotonic() + 10
                while len(got) < st.daemon.counters.parts and time.monotonic() < end:
                    time.sleep(0.01)
        finally:
            sub.undeclare()
            close_session(host)
    t_log = np.array([t for t, _ in log], dtype=np.float64) / 1e6
    c_log = np.array([c for _, c in log], dtype=np.float64)
    whole, belt, daemon, stages = [], [], [], collections.defaultdict(list)
    for t_recv, rec in got:
        marks = probe.parts.get((rec.get("encoder_start"), rec.get("encoder_end")))
        if marks is None:
            continue
        i = int(np.argmin([abs(start + p.y_mm * cpm - rec["centre_count"]) for p in parts]))
        tail = start + parts[i].bounds()[3] * cpm
        closing = marks["t_us"] / 1e6 - float(np.interp(tail, c_log, t_log))    # recording's clock
        belt.append(closing * 1e3)
        daemon.append((t_recv - marks["received"]) * 1e3)
        whole.append(belt[-1] + daemon[-1])
        add_stages(stages, dict(marks, received_sub=t_recv), rec.get("decision"))
    load = os.getloadavg()[0]
    print(f"alone: machine load average {load:.1f} on {os.cpu_count()} cores; baseline now: plain numpy CoG "
          f"{_cog_rate():,.0f} profiles/s at 752x480 per CPU s; {len(got)} parts of {n_parts} on Zenoh")
    if whole:
        w = np.array(whole)
        p95 = np.percentile(w, 95)
        print(f"alone: latency tail leaves the laser line -> part on Zenoh at {speed_mm_s:.0f} mm/s: median "
              f"{np.median(w):.0f} ms, p95 {p95:.0f} ms, max {w.max():.0f} ms {verdict(p95)}; of it the belt to the closing frame median "
              f"{np.median(belt):.0f} ms, p95 {np.percentile(belt, 95):.0f} ms (a frame every "
              f"{1e3 / fps:.0f} ms), the daemon (frame taken -> subscriber) median {np.median(daemon):.1f} ms, "
              f"p95 {np.percentile(daemon, 95):.1f} ms, max {max(daemon):.1f} ms")
    print_stages("alone", stages)


def main() -> int:
    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--parts", type=int, default=5, help="parts in the capacity recording (its frames are held in memory once)")
    ap.add_argument("--live-s", type=float, default=60.0, help="seconds of the live demo run")
    ap.add_argument("--speed", type=float, default=45.0, help="belt speed of the live run, mm/s")
    ap.add_argument("--port", type=int, default=17490, help="first of the TCP ports on 127.0.0.1 it listens on (two)")
    ap.add_argument("--skip-live", action="store_true")
    ap.add_argument("--skip-capacity", action="store_true")
    ap.add_argument("--skip-alone", action="store_true")
    ap.add_argument("--skip-split", action="store_true", help="no live runs with the camera and MCU in their own process")
    from stripeline.proto.argtypes import int_range

    ap.add_argument("--trigger-interval", type=int_range(1, 32_767), default=BUDGET_TRIGGER_INTERVAL,
                    help="encoder counts between camera triggers in the live runs (3, the default: the issue's 81 fps "
                         "camera at 45 mm/s; 6: the demo's 40 fps)")
    ap.add_argument("--camera-nice", type=int_range(-20, 19), default=None,
                    help="an experiment: the split run's camera process (renderer, plant, s51) at this nice value, "
                         "as a station's camera is a device that is never late (below 0 needs the privilege)")
    ap.add_argument("--skip-in-process", action="store_true",
                    help="no live run with the renderer and plant in the daemon's process (the old figure)")
    ap.add_argument("--alone-parts", type=int, default=16, help="parts in the daemon-alone recording")
    ap.add_argument("--nice-processing", type=int_range(-20, 19), default=None,
                    help="the daemon's processing thread's nice value (config processing.nice) in the live and alone "
                         "runs; default: the demo's (sim.demo.station_nice: -10 where the process may, else 0)")
    ap.add_argument("--switch-interval", type=float, default=None,
                    help="the interpreter's thread switch interval, s (default: Python's, 0.005)")
    args = ap.parse_args()
    if args.switch_interval is not None:
        sys.setswitchinterval(args.switch_interval)
    from stripeline.sim.demo import station_nice

    nice = station_nice() if args.nice_processing is None else args.nice_processing
    print(f"bench_station: thread switch interval {sys.getswitchinterval() * 1e3:.1f} ms; the daemon's processing "
          f"thread at nice {nice} (config processing.nice, as `stripeline demo` runs it; the process's own is "
          f"{os.nice(0)}): the simulated camera and MCU, which a station's board does not run, share its two cores")
    if not args.skip_capacity:
        capacity(args.parts, args.port)
    if not args.skip_alone:
        alone(args.alone_parts, args.port + 2, args.speed, args.trigger_interval, nice)
    if not args.skip_live:
        figures = {}
        if not args.skip_split:
            figures["split"] = live(args.live_s, args.port + 1, args.speed, split=True,
                                    trigger_interval=args.trigger_interval, camera_nice=args.camera_nice,
                                    processing_nice=nice)
        if not args.skip_in_process:
            figures["in-process"] = live(args.live_s, args.port + 3, args.speed, split=False,
                                         trigger_interval=args.trigger_interval, processing_nice=nice)
        for name, f in figures.items():
            if f:
                applies = ("the budget's figure: a station's camera and MCU are outside the daemon's process"
                           if name == "split" else "the old figure: renderer and plant lock-step share the daemon's "
                           "interpreter (GIL), which no real station does")
                print(f"live summary, {name}: tail -> part on Zenoh median {f['median']:.0f} ms, p95 {f['p95']:.0f} ms "
                      f"over {f['parts']} parts at load {f['load']:.1f} [{applies}]"
                      + (" " + verdict(f["p95"]) if name == "split" else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())

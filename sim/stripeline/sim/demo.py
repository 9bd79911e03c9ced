"""`stripeline demo`: the whole simulated station: firmware in s51 with the plant, live renderer, edge daemon, dashboard."""

from __future__ import annotations

import bisect
import dataclasses
import json
import os
import random
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from stripeline.proto.argtypes import finite_float, int_range

DEMO_ENDPOINT = "tcp/127.0.0.1:7447"
DEMO_TOKEN = "demo-token-change-me"
# the demo camera's pre-drawn dark frames (laser_render.RenderOptions.dark_frames): 0.3 s of frames at 81 fps, so a
# dark pixel's noise comes back once in 24 frames (~13 mm of belt at 45 mm/s), never in two frames running
DARK_FRAMES = 24
PWM_STEPS, PWM_STEP_DUTY = 9, 28     # the firmware's software PWM (mcu/conveyor.c, conveyor_tick)


@dataclass(frozen=True)
class DemoGeometry:
    """Where things are along the belt (plant belt coordinates, mm) and how fast it runs."""

    laser_mm: float = 110.0          # the laser line, between IR gate A (60 mm) and gate B (160 mm)
    diverter_mm: float = 310.0       # the reject diverter, downstream of the laser
    speed_mm_s: float = 45.0         # the belt the firmware's PWM steps give nearest this (see DemoScene.duty)
    trigger_interval: int = 6        # counts between camera triggers (1.13 mm at 5.3 counts/mm)
    image_size: tuple = (376, 240)   # half of paper 001's 752x480 at twice the pixel footprint: renders in ~15 ms
    mm_per_px: float = 0.42
    gap_mm: tuple = (25.0, 45.0)     # free belt between parts, uniform
    # the colour head (issue 14): 40 mm past the laser, so a class it names can still be rejected and a part's
    # message waits less than one part's pitch for its shot; near enough to the entry gate that its captures and
    # the rejects in flight fit the firmware's 4-slot schedule (at 90 mm past the laser, runs of failing parts
    # filled it: "queue full"); its camera at the demo size of docs/colour.md
    colour_head_mm: float = 150.0
    colour_size: tuple = (640, 480)


def random_parts(n: int, rng: random.Random, defect_rate: float = 0.1):
    """Parts of the three default classes in random order (paper 001's cylinders: flat, low slope, steep slope),
    with a few defective ones (too low: fail the recipe's max_height_mm limit). Returns PartSpec-style dicts."""
    out = []
    for _ in range(n):
        kind = rng.choice(("flat", "low-slope", "steep-slope"))
        radius = rng.uniform(16.0, 19.0)
        spec = {"kind": "cylinder", "x_mm": rng.uniform(-10.0, 10.0), "radius_mm": radius,
                "slope_dir_deg": rng.uniform(0.0, 360.0)}
        if kind == "flat":
            spec.update(height_mm=rng.uniform(18.0, 22.0), slope_deg=rng.uniform(0.0, 2.0))
        elif kind == "low-slope":
            spec.update(height_mm=rng.uniform(20.0, 24.0), slope_deg=rng.uniform(9.0, 16.0))
        else:
            spec.update(height_mm=rng.uniform(22.0, 26.0), slope_deg=rng.uniform(28.0, 34.0))
        if rng.random() < defect_rate:
            # a part that came out of the press far too thin: flat, but below the 3 mm minimum height
            spec.update(height_mm=rng.uniform(2.0, 2.6), slope_deg=0.0)
        out.append(spec)
    return out


class DemoScene:
    """The plant scenario and the renderer's view of the same parts, kept in one place so they agree."""

    def __init__(self, n_parts: int = 2000, seed: int = 1, geometry: DemoGeometry = DemoGeometry(),
                 specs: list[dict] | None = None, colour: bool = False) -> None:
        from .laser_parts import PartSpec, class_for_top_range
        from .laser_scene import paper_calibration
        from .plant import Part, Plant, Scenario

        self.geometry = g = geometry
        # what a camera process needs to build the same scene in its own interpreter (camera_process.py)
        self.seed, self.n_parts, self.custom_specs = seed, n_parts, specs is not None
        rng = random.Random(seed)
        specs = list(specs) if specs is not None else random_parts(n_parts, rng)
        parts, self.truth = [], []
        for i, spec in enumerate(specs):
            shape = PartSpec(y_mm=0.0, **spec)
            x0, x1, y0, y1 = shape.bounds()
            parts.append(Part(length_mm=y1 - y0, gap_mm=rng.uniform(*g.gap_mm), payload={"index": i, **spec}))
            t = shape.truth()
            self.truth.append({"index": i, "class": class_for_top_range(t["top_range_mm"]), **t})
        # the first part starts just upstream of gate A, so the belt is busy within a few seconds
        self.colour = colour        # a station with the colour head too (both heads measure every part)
        self.scenario = Scenario(parts=parts, start_mm=40.0, speed_max_mm_s=200.0, seed=seed,
                                 colour_head_mm=g.colour_head_mm if colour else None)
        self.counts_per_mm = self.scenario.counts_per_mm
        self.calibration = paper_calibration(image_size=g.image_size, mm_per_px=g.mm_per_px,
                                             mm_per_count=1.0 / self.counts_per_mm)
        self.covered_parts: set[int] = set()     # parts whose colour shot is taken with the lens covered
        self._colour = None
        if colour:
            from .colour_head import HeadRig, truth_section
            # the head's truth (the demo's calibration is the renderers' truth, as for the laser)
            self.colour_rig = HeadRig(cam_size=tuple(g.colour_size), head_offset_mm=g.colour_head_mm - g.laser_mm)
            self.calibration["colour_head"] = truth_section(self.colour_rig, 1.0 / self.counts_per_mm)
        # Each part in the renderer's belt-fixed map frame: map y = Y is under the laser when the belt has
        # travelled Y mm, i.e. when the part's centre reaches the laser line.
        # where the plant puts each part at the start (its own convention for gaps, read back, not re-derived)
        fronts = [front for _, front, _, _ in sorted(Plant(self.scenario).parts_now())]
        self.fronts0 = fronts
        self.specs = []
        for p, f0, spec in zip(parts, fronts, specs):
            y = g.laser_mm - f0 + p.length_mm / 2
            self.specs.append(PartSpec(y_mm=y, **spec))
        self._ys = [s.y_mm for s in self.specs]
        self.gate_to_laser = int(round((g.laser_mm - self.scenario.gate_a_mm) * self.counts_per_mm))
        self.reject_offset = int(round((g.diverter_mm - g.laser_mm) * self.counts_per_mm))
        self._renderer = None
        self._rng = None

    @property
    def duty(self) -> int:
        """The motor duty for the asked speed. The firmware's software PWM has PWM_STEPS steps (mcu/conveyor.c:
        on while duty > step * PWM_STEP_DUTY), so a duty drives k/PWM_STEPS of full speed; pick the k nearest the
        asked speed and a duty in the middle of its band (255 * v / v_max gave 64 mm/s for 45 asked)."""
        k = max(1, min(PWM_STEPS, round(PWM_STEPS * self.geometry.speed_mm_s / self.scenario.speed_max_mm_s)))
        return min(255, (k - 1) * PWM_STEP_DUTY + PWM_STEP_DUTY // 2)

    @property
    def belt_speed_mm_s(self) -> float:
        """The steady belt speed that duty gives (before the roller's ripple)."""
        k = sum(self.duty > step * PWM_STEP_DUTY for step in range(PWM_STEPS))
        return self.scenario.speed_max_mm_s * k / PWM_STEPS

    def parts_near(self, belt_mm: float, reach_mm: float = 60.0):
        lo = bisect.bisect_left(self._ys, belt_mm - reach_mm)
        hi = bisect.bisect_right(self._ys, belt_mm + reach_mm)
        return self.specs[lo:hi]

    def render(self, belt_mm: float, _parts=None):
        """The camera frame when the belt has travelled belt_mm (runs in the daemon's capture thread)."""
        if self._renderer is None:
            import numpy as np

            from stripeline.edge.calibration import Calibration
            from .laser_render import LaserRenderer, RenderOptions
            # a live camera's frames: dark pixels from pre-drawn frames (RenderOptions.dark_frames), the stripe's fresh
            self._renderer = LaserRenderer(Calibration.from_dict(self.calibration), RenderOptions(dark_frames=DARK_FRAMES))
            self._rng = np.random.default_rng(7)
        return self._renderer.render(belt_mm, self.parts_near(belt_mm), self._rng)

    def render_colour(self, belt_mm: float, _parts=None):
        """The colour head's shot (H x W x 3 RGB) when the belt has travelled belt_mm (its CAPTURE pulse)."""
        from .colour_head import HeadScene, render_shot

        rig, mpc = self.colour_rig, 1.0 / self.counts_per_mm
        if self._colour is None:
            from stripeline.edge.oneshot.transitions import transition_pattern
            self._colour = transition_pattern(proj_width=rig.proj_size[0], proj_height=rig.proj_size[1]).to_image()
        axis = belt_mm - rig.head_offset_mm          # the map y under the head's axis now
        near = self.parts_near(axis)
        index = min(range(len(self._ys)), key=lambda i: abs(self._ys[i] - axis)) if near else None
        scene = HeadScene(near, int(round(belt_mm / mpc)), mpc, seed=int(belt_mm * 10) % 2**31,
                          covered="lens" if index in self.covered_parts else None)
        return render_shot(rig, scene, self._colour, supersample=1).image

    def part_centre_at(self, index: int, belt_mm: float) -> float:
        """Belt coordinate (mm) of part `index`'s centre when the belt has travelled belt_mm."""
        return self.fronts0[index] + belt_mm - self.scenario.parts[index].length_mm / 2

    def station_config(self, workdir: Path, mcu_url: str, listen=(DEMO_ENDPOINT,), connect=(), mode="peer",
                       store: Path | None = None, processing_nice: int = 0):
        from stripeline.edge.daemon.config import StationConfig

        calib_path = workdir / "calibration.json"
        calib_path.write_text(json.dumps(self.calibration, indent=2) + "\n")
        return StationConfig.from_dict({
            "station": "demo1",
            "calibration": str(calib_path),
            "store": str(store or workdir / "demo1.sqlite"),
            "mcu": {"url": mcu_url, "trigger_interval": self.geometry.trigger_interval,
                    "gate_to_laser": self.gate_to_laser, "reject_offset": self.reject_offset,
                    "padding": 10, "duty": self.duty},
            "camera": {"source": "renderer"},
            "processing": {"queue_frames": 64, "nice": int(processing_nice)},
            "alarms": {"belt_speed_mm_s": round(self.belt_speed_mm_s, 1)},   # arms the speed rule (alarms.py)
            "zenoh": {"mode": mode, "listen": list(listen), "connect": list(connect), "token": DEMO_TOKEN},
            # the simulated colour camera renders a shot in about a second on a loaded machine: a part waits
            # that long past the head for its shot (the station's own processing is far quicker)
            **({"colour": {"source": "renderer", "gate_to_head": self.scenario.colour_head_counts, "wait_s": 10.0}}
               if self.colour else {}),
        })


# The demo's daemon gives its processing thread this nice value where it may (config processing.nice): a station's
# service would (docs/station.md), and here the simulated camera and MCU, which a station's board does not run, share
# its two cores. Without the privilege the demo asks for nothing (a refused nice value is a fault).
STATION_NICE = -10


def station_nice() -> int:
    """STATION_NICE where this process may lower a nice value (root, or RLIMIT_NICE allows it), else 0."""
    import resource

    if os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_NICE)[0] >= 20 - STATION_NICE:
        return STATION_NICE
    return 0


class DemoRun:
    """Emulated MCU + renderer camera + edge daemon, as a context manager (tests use it directly).

    `realtime=False` lets the simulation run as fast as s51 and the renderer allow: the trigger callback then
    waits for the camera instead of dropping exposures (simulated time simply runs slower); `wait_for_camera`
    asks for that waiting in real-time runs too.

    `camera_process=True` runs the MCU, plant and renderers in their own process (camera_process.py), as a
    real station's camera and MCU are outside the daemon's: the daemon opens the MCU's pty by its path and reads
    the cameras' frames from their stream sockets. `mcu` is then None; `camera` is that process's handle and
    `camera_summary` its report (belt log, drops) once the run is over."""

    def __init__(self, scene: DemoScene, workdir: Path, realtime: bool = True, listen=(DEMO_ENDPOINT,),
                 connect=(), mode="peer", on_part=None, record_to=None, wait_for_camera: bool | None = None,
                 zenoh_options: dict | None = None, camera_process: bool = False,
                 camera_nice: int | None = None, processing_nice: int = 0) -> None:
        self.scene, self.workdir, self.realtime = scene, Path(workdir), realtime
        # the plant waits for the camera (simulated time slows) instead of losing exposures: always off the
        # wall clock, and in tests on a loaded machine, where drops would test the machine, not the station
        self.wait_for_camera = (not realtime) if wait_for_camera is None else wait_for_camera
        self.listen, self.connect, self.mode, self.on_part = listen, connect, mode, on_part
        self.record_to = record_to
        self.zenoh_options = dict(zenoh_options or {})   # open_session's config_file/settings (-c, --cfg)
        self.camera_process = camera_process
        self.camera_nice = camera_nice       # the camera process's nice value (camera_handle.CameraProcess)
        self.processing_nice = processing_nice   # the daemon's processing thread's (config processing.nice)
        self.camera = self.camera_summary = None
        # (the trigger interval is the daemon's to set on the MCU: the camera process need not know it)
        same = dataclasses.replace(scene.geometry, speed_mm_s=DemoGeometry.speed_mm_s,
                                   trigger_interval=DemoGeometry.trigger_interval) == DemoGeometry()
        if camera_process and (scene.custom_specs or not same):
            raise ValueError("camera_process=True rebuilds the scene from its seed, part count and speed: a scene "
                             "with its own specs or geometry runs in-process (camera_process=False)")

    def __enter__(self) -> "DemoRun":
        if self.camera_process:
            return self._enter_split()
        from stripeline.edge.camera.rendered import RenderedSource
        from .hil import EmulatedMcu

        self.source = RenderedSource(self.scene.render, queue_size=32, block=self.wait_for_camera)
        self.colour_source = None
        on_capture = None
        if self.scene.colour:
            # the colour camera: a shot per CAPTURE pulse, numbered like the pulses (the daemon pairs the k-th
            # shot with the k-th CAPTURE event the link brings)
            self.colour_source = RenderedSource(self.scene.render_colour, queue_size=4, block=self.wait_for_camera)
            on_capture = lambda rec: self.colour_source.trigger(self.mcu.plant.pulses["capture"], rec.belt_mm, None)  # noqa: E731
        self.mcu = EmulatedMcu(self.scene.scenario, realtime=self.realtime, on_capture=on_capture,
                               on_trigger=lambda k, count, belt_mm: self.source.trigger(k, belt_mm, None))
        self.mcu.start()
        try:
            self._start_station(self.mcu.url)
        except BaseException:
            self.mcu.stop()
            raise
        return self

    def _enter_split(self) -> "DemoRun":
        from stripeline.edge.camera.stream import StreamSource
        from .camera_handle import CameraProcess

        self.mcu = None
        self.camera = CameraProcess(self.workdir / "camera", seed=self.scene.seed, n_parts=self.scene.n_parts,
                                    speed_mm_s=self.scene.geometry.speed_mm_s, colour=self.scene.colour,
                                    wait_for_camera=self.wait_for_camera, realtime=self.realtime,
                                    nice=self.camera_nice)
        try:
            self.source = StreamSource(self.camera.laser_socket)
            self.colour_source = StreamSource(self.camera.colour_socket) if self.camera.colour_socket else None
            self._start_station(self.camera.mcu_url)
        except BaseException:
            self.camera.stop()
            raise
        return self

    def _start_station(self, mcu_url: str) -> None:
        """The edge daemon on the MCU at `mcu_url` and this run's camera sources (either way of running)."""
        from stripeline.edge.daemon.station import Station

        config = self.scene.station_config(self.workdir, mcu_url, self.listen, self.connect, self.mode,
                                           processing_nice=self.processing_nice)
        config.zenoh_options = self.zenoh_options
        self.station = Station(config, source=self.source, on_part=self.on_part,
                               record_to=self.record_to, colour_source=self.colour_source).__enter__()

    def __exit__(self, *exc) -> None:
        try:
            self.station.close()
        finally:
            if self.camera is not None:
                self.camera_summary = self.camera.stop()
            else:
                self.mcu.stop()


def register(subparsers) -> None:
    from stripeline.proto.session import add_zenoh_args

    p = subparsers.add_parser("demo", help="run the whole simulated station and its web dashboard")
    p.add_argument("--headless", action="store_true", help="no web dashboard (for tests and CI)")
    p.add_argument("--duration", type=finite_float(0, None, "s", lo_open=True), default=None, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--port", type=int_range(1, 65535), default=8080, help="dashboard port on 127.0.0.1 (default 8080)")
    p.add_argument("--seed", type=int_range(0, 2**32 - 1), default=1, help="random order of the parts")
    p.add_argument("--speed", type=finite_float(1.0, 200.0, "mm/s"), default=DemoGeometry.speed_mm_s, help="belt speed, mm/s (default 45; the firmware's PWM gives steps of 22 mm/s)")
    p.add_argument("--no-colour", action="store_true",
                   help="the laser head only (default: the colour head measures every part too, issue 14)")
    p.add_argument("--in-process", action="store_true",
                   help="run the emulated MCU, plant and renderers inside the daemon's process (default: their own "
                        "process, reached over the MCU's pty and the cameras' stream sockets, as on a real station)")
    p.add_argument("--record", metavar="DIR", default=None,
                   help="also save the session as a scan recording (replay it with `edge run`, camera source recording)")
    add_zenoh_args(p, listen=[DEMO_ENDPOINT])
    p.set_defaults(func=run)


def run(args) -> int:
    from stripeline.proto.session import close_session, endpoints_from_args, open_session, session_options, wait_until_stopped
    from stripeline.host.model import HostModel

    mode, connect, listen = endpoints_from_args(args)
    scene = DemoScene(seed=args.seed, geometry=DemoGeometry(speed_mm_s=args.speed), colour=not args.no_colour)
    workdir = Path(tempfile.mkdtemp(prefix="stripeline-demo-"))
    counts = {}

    def on_part(result):
        r = result.record
        counts[r["class"]] = counts.get(r["class"], 0) + 1
        colour = r.get("heads", {}).get("colour")
        both = (f"  colour {colour['max_height_mm']:5.1f} mm" if colour else
                f"  colour head missing: {r['missing_reason']}" if r.get("missing_head") == "colour" else "")
        print(f"part #{r['seq']:<4} {r['class']:<12} {r['decision']:<4} max {r['max_height_mm']:5.1f} mm{both}"
              f"{'  -> reject at count %d' % r['reject_at'] if 'reject_at' in r else ''}", flush=True)

    t0 = time.monotonic()
    try:
        with DemoRun(scene, workdir, realtime=True, listen=listen, connect=connect, mode=mode, on_part=on_part,
                     record_to=args.record, zenoh_options=session_options(args),
                     camera_process=not args.in_process, processing_nice=station_nice()) as demo:
            where = (f"{demo.mcu.url}" if demo.mcu is not None else
                     f"{demo.camera.mcu_url}; camera and MCU in process {demo.camera.pid}")
            print(f"demo: firmware in s51 ({where}), edge 'demo1' on {listen}, token {DEMO_TOKEN!r}", flush=True)
            if args.headless:
                wait_until_stopped(args.duration)
            else:
                from stripeline.host.web import WebServerThread
                # the dashboard is an ordinary Zenoh peer of the edge, as it would be on another machine
                session = open_session("peer", [ep for ep in listen if not ep.endswith(":0")] or connect, [],
                                       **session_options(args))
                model = HostModel(session).start()
                try:
                    web = WebServerThread(model, "127.0.0.1", args.port)
                    print(f"dashboard: {web.url}  (Ctrl-C stops)", flush=True)
                    try:
                        wait_until_stopped(args.duration)
                    finally:
                        web.close()
                finally:
                    model.close()
                    close_session(session)
            c = demo.station.daemon.counters
            camera_dropped = demo.source.dropped    # exposures the renderer could not keep up with
            colour = demo.station.daemon.status()["counters"] if scene.colour else None
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    minutes = (time.monotonic() - t0) / 60
    print(f"demo: {c.parts} parts in {minutes:.1f} min ({c.parts / max(minutes, 1e-9):.1f}/min) "
          f"{dict(sorted(counts.items()))}; frames {c.frames_captured}, dropped at capture "
          f"{c.dropped_capture + camera_dropped}, at processing {c.dropped_processing}, "
          f"rejects {c.rejects_scheduled}, max latency {c.max_latency_ms:.0f} ms", flush=True)
    if colour is not None:
        print(f"demo: colour head ({'x'.join(map(str, scene.geometry.colour_size))} camera): {colour['colour_parts']} "
              f"parts measured by both heads, {colour['colour_missing']} with the colour head missing (hit rate "
              f"{colour['colour_hit_rate']:.0%}), {colour['colour_disagree']} disagreeing; shots dropped "
              f"{colour['colour_dropped']}, {colour['colour_max_ms']:.0f} ms the longest per shot; a part waited at "
              f"most {colour['colour_wait_max_ms'] / 1000:.1f} s past the laser for its shot", flush=True)
    return 0

"""The daemon core's threading and bookkeeping with a scripted belt: pairing by trigger counter (reports that
trail the frames), part windows from gate edges, stored-before-published, reject at the part's count, drops counted.
The laser pipeline is a small stand-in here (the whole run over the real pipeline and MCU is test_station_run.py)."""

import threading

import numpy as np
import pytest

from stripeline.edge.camera.rendered import RenderedSource
from stripeline.edge.daemon.config import StationConfig
from stripeline.edge.daemon.core import EdgeDaemon
from stripeline.edge.store import PartStore

GATE_TO_LASER = 100
REJECT_OFFSET = 400


class HeightPipeline:
    """Stand-in: each frame's brightest pixel is the height under the laser; a part is what rose above 0.5.
    It keeps every frame (the scans here are short) and never knows a stretch is clear, so windows are cut
    at the hard bound (ready_delay_counts, 0 here)."""

    min_padding_counts = 0
    ready_delay_counts = 0
    tops_lit_later = True

    def __init__(self):
        self.seen = []
        self.recipes = []

    def add_frame(self, image, encoder):
        self.seen.append((encoder, float(image.max())))
        return np.array([image.max()], np.float32)

    def cut(self, start, end):
        hs = [h for e, h in self.seen if start <= e <= end and h > 0.5]
        if not hs:
            return []
        h = max(hs)
        cls = "tall" if h > 5 else "short"
        return [({"class": cls, "decision": "fail" if h > 8 else "pass", "max_height_mm": h},
                 np.full((2, len(hs)), h, np.float32), {"pitch_mm": [1, 1]})]

    @staticmethod
    def live(profile):
        return profile

    def part_spans(self, profile, gap):
        return []

    def clear_of(self, profile, start, end):
        return False

    def forget_before(self, count):
        return 0

    def reload(self, recipe_path):
        self.recipes.append(recipe_path)


class ScriptedMcu:
    def __init__(self):
        self.rejects = []
        self.motor_calls = []
        self.daemon = None

    def attach(self, daemon):
        self.daemon = daemon

    def detach(self):
        pass

    def schedule_reject(self, count):
        self.rejects.append((count, self.daemon.belt.encoder))

    def motor(self, on):
        self.motor_calls.append(on)

    def info(self):
        return {"kind": "scripted"}


def config(**kw):
    return StationConfig.from_dict({"station": "core1", "zenoh": {"token": "0123456789abcdef"},
                                    "mcu": {"gate_to_laser": GATE_TO_LASER, "reject_offset": REJECT_OFFSET,
                                            "trigger_interval": 4}, "processing": kw})


def test_core_cuts_each_part_once_and_schedules_its_reject(tmp_path):
    parts = [(200, 260, 3.0), (400, 470, 9.0), (600, 640, 6.0), (820, 900, 9.5)]   # gate in, gate out, height
    height_at = lambda c: max([h for a, b, h in parts if a + GATE_TO_LASER <= c <= b + GATE_TO_LASER] + [0.0])
    source = RenderedSource(lambda pos, _: np.full((6, 6), pos, np.float32), queue_size=10_000)
    store = PartStore(tmp_path / "s.sqlite", "core1")
    mcu = ScriptedMcu()
    pipeline = HeightPipeline()
    daemon = EdgeDaemon(config(queue_frames=10_000), source, pipeline, store, mcu=mcu).start()
    delayed = []
    n = 0
    for c in range(0, 1400):
        daemon.belt.note(c * 1e-3, c)         # the MCU's count as it runs
        for a, b, _ in parts:
            if c == a:
                daemon.on_gate(True, c)
            if c == b:
                daemon.on_gate(False, c)
        if c % 4 == 0:
            source.trigger(n, height_at(c), [])
            delayed.append((n, c))
            n += 1
            if len(delayed) > 3:             # the serial report trails the exposure by a few triggers
                daemon.on_trigger(*delayed.pop(0))
        if c % 8 == 0:
            threading.Event().wait(0.002)   # a belt the processing can keep up with
    for d in delayed:
        daemon.on_trigger(*d)
    assert daemon.drain()
    daemon.stop()
    recs = [p.record for p in store.since(0)]
    assert [r["class"] for r in recs] == ["short", "tall", "tall", "tall"]
    assert [r["max_height_mm"] for r in recs] == [3.0, 9.0, 6.0, 9.5]
    assert [(r["encoder_start"], r["encoder_end"]) for r in recs] == [(a + 100, b + 100) for a, b, _ in parts]
    # failing parts: reject at the window's centre plus the offset, scheduled before that count came
    want = [((a + b) // 2 + GATE_TO_LASER + REJECT_OFFSET) for a, b, h in parts if h > 8]
    assert [r for r, _ in mcu.rejects] == want
    assert all(now < at for at, now in mcu.rejects)
    assert [r.get("reject_at") for r in recs if r["decision"] == "fail"] == want
    assert daemon.counters.parts == 4 and daemon.counters.dropped_processing == 0
    assert daemon.counters.frames_processed == n
    store.close()


def test_core_counts_drops_when_processing_falls_behind(tmp_path):
    source = RenderedSource(lambda pos, _: np.zeros((4, 4), np.float32), queue_size=10_000)
    store = PartStore(tmp_path / "s.sqlite", "core1")

    class SlowPipeline(HeightPipeline):
        def add_frame(self, image, encoder):
            threading.Event().wait(0.01)
            return super().add_frame(image, encoder)

    daemon = EdgeDaemon(config(queue_frames=4), source, SlowPipeline(), store).start()
    for n in range(200):
        daemon.on_trigger(n, 4 * n)
        source.trigger(n, 0.0, [])
    assert daemon.drain()
    daemon.stop()
    c = daemon.counters
    assert c.dropped_capture > 0
    # every frame the camera delivered is accounted for: processed or counted as dropped
    assert c.frames_captured == 200
    assert c.frames_captured == c.frames_processed + c.dropped_capture + c.dropped_processing
    assert daemon.status()["counters"]["dropped_capture"] == c.dropped_capture
    store.close()


def test_free_running_frames_get_counts_interpolated_from_mcu_time(tmp_path):
    """A camera without a hardware trigger: each frame's count comes from the MCU's timestamped counts."""
    from stripeline.edge.camera.base import CameraSource, Frame

    class FreeRunning(CameraSource):
        hardware_triggered = False
        info, warnings = {"source": "test"}, []

        def __init__(self):
            self.ready = threading.Event()

        def frames(self, stop):
            self.ready.wait(5)
            for i in range(50):
                # 100 fps, timestamps between the MCU samples
                yield Frame(np.zeros((2, 2), np.float32), 5_000 + i * 10_000, i)

    store = PartStore(tmp_path / "s.sqlite", "core1")
    pipeline = HeightPipeline()
    source = FreeRunning()
    daemon = EdgeDaemon(config(), source, pipeline, store, mcu=ScriptedMcu()).start()
    # MCU status every 128 ms: 2 counts per ms, then the belt slows to 1 count per ms after 256 ms
    t, c = 0, 0
    while t <= 2_000_000:
        daemon.on_count(t, c)
        c += 256 if t < 256_000 else 128
        t += 128_000
    source.ready.set()
    threading.Event().wait(0.5)
    assert daemon.drain()
    daemon.stop()
    want = [round(2 * (5 + 10 * i)) if 5 + 10 * i <= 256 else round(512 + (5 + 10 * i - 256)) for i in range(50)]
    assert [e for e, _ in pipeline.seen] == want
    assert abs(daemon.belt.speed_mm_s - 1000.0) < 1e-6     # 1 count/ms at 1 mm/count


# the status sample's counters as proto/zenoh.md documents them
DOCUMENTED_COUNTERS = {"frames_captured", "dropped_capture", "dropped_processing", "trigger_gaps", "serial_errors",
                       "frames_processed", "parts", "rejects_scheduled", "rejects_late", "empty_windows",
                       "max_latency_ms", "last_latency_ms"}


def test_commands_drive_the_mcu_and_status_reports_them(tmp_path):
    from stripeline.edge.daemon.control import DaemonError
    from stripeline.edge.daemon.ports import McuEvents

    store = PartStore(tmp_path / "s.sqlite", "core1")
    mcu = ScriptedMcu()
    pipeline = HeightPipeline()
    source = RenderedSource(lambda pos, _: np.zeros((2, 2), np.float32))
    daemon = EdgeDaemon(config(), source, pipeline, store, mcu=mcu).start()
    try:
        assert mcu.daemon is daemon and isinstance(daemon, McuEvents)   # the MCU's events come to the daemon
        assert daemon.running
        daemon.on_fault("MCU fault: jam (code 2) at count 10")
        assert daemon.controls.stop({}) == {"running": False} and not daemon.running
        status = daemon.status()
        assert status["running"] is False and status["faults"] == ["MCU fault: jam (code 2) at count 10"]
        assert daemon.controls.start({}) == {"running": True} and daemon.running
        assert mcu.motor_calls == [False, True]
        assert list(daemon.faults) == []          # a start clears the faults shown
        with pytest.raises(DaemonError, match="needs"):
            daemon.controls.recipe({})
        assert daemon.controls.recipe({"recipe": "r.toml"}) == {"recipe": "r.toml"} and pipeline.recipes == ["r.toml"]
        assert set(daemon.controls.commands()) == {"start", "stop", "recipe"}
        status = daemon.status()
        assert set(status) - {"fault_log"} == {"running", "belt_speed_mm_s", "encoder", "queue", "counters",
                                               "faults", "camera", "camera_warnings", "mcu"}
        assert DOCUMENTED_COUNTERS <= set(status["counters"])
        assert status["camera"] == {"source": "renderer", "hardware_triggered": True}
        assert status["mcu"] == {"kind": "scripted"}
    finally:
        daemon.stop()
    replay = EdgeDaemon(config(), RenderedSource(lambda pos, _: np.zeros((2, 2), np.float32)), HeightPipeline(),
                        store).start()
    try:
        for command in (replay.controls.start, replay.controls.stop):
            with pytest.raises(DaemonError, match="no MCU link"):
                command({})
        assert replay.status()["mcu"] is None
    finally:
        replay.stop()
        store.close()


def test_faults_are_listed_once_each_and_bounded():
    from stripeline.edge.daemon.faults import Faults

    faults = Faults(keep=3)
    assert faults.add("a") and not faults.add("a")
    for text in "bcd":
        faults.add(text)
    assert list(faults) == ["b", "c", "d"]        # the newest three; the oldest went first

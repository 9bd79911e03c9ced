"""processing.nice: the daemon's processing thread runs at the configured nice value (its own thread's, not the
daemon's other threads'), and a value the process may not take is a fault that says what to do, not a crash."""

import os
import threading

import numpy as np

from stripeline.edge.camera.rendered import RenderedSource
from stripeline.edge.daemon.core import EdgeDaemon
from stripeline.edge.store import PartStore

from test_station_daemon_core import HeightPipeline, ScriptedMcu, config


class PriorityPipeline(HeightPipeline):
    """Notes the nice value of the thread each frame is processed on."""

    def __init__(self):
        super().__init__()
        self.nice_seen = []

    def add_frame(self, image, encoder):
        self.nice_seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        return super().add_frame(image, encoder)


def run_frames(tmp_path, nice: int):
    source = RenderedSource(lambda pos, _: np.full((6, 6), pos, np.float32), queue_size=100)
    pipeline = PriorityPipeline()
    daemon = EdgeDaemon(config(nice=nice), source, pipeline, PartStore(tmp_path / "s.sqlite", "core1"),
                        mcu=ScriptedMcu()).start()
    for n in range(5):
        daemon.belt.note(n * 1e-3, 4 * n)
        source.trigger(n, 0.0, [])
        daemon.on_trigger(n, 4 * n)
    assert daemon.drain()
    faults = [f.text for f in daemon.faults.entries()]
    daemon.stop()
    return pipeline.nice_seen, faults


def test_the_processing_thread_takes_its_nice_value_and_the_caller_keeps_its_own(tmp_path):
    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    raised = min(own + 3, 19)                 # raising a nice value needs no privilege
    seen, _ = run_frames(tmp_path, raised)
    assert seen and set(seen) == {raised}
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == own


def test_a_nice_value_the_process_may_not_take_is_a_fault_naming_the_setting(tmp_path, monkeypatch):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "setpriority", refuse)
    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    seen, faults = run_frames(tmp_path, -10)
    assert seen and set(seen) == {own}        # it went on processing at the daemon's priority
    text = " ".join(faults)
    assert "processing.nice = -10 not applied" in text and "CAP_SYS_NICE" in text

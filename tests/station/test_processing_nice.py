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


def test_the_mcu_reader_and_the_part_flusher_take_the_same_nice_value(tmp_path):
    """The threads a part's result waits on besides processing (its trigger report's reader, its publication's
    flusher) run at the processing thread's nice value: none of them left behind at the daemon's own."""
    from stripeline.edge.link.transport import Transport
    from stripeline.edge.publish import PartPublisher
    from stripeline.proto.session import close_session, open_session

    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    raised = min(own + 3, 19)

    class NotingPort:
        in_waiting = 0
        seen: list = []

        def read(self, size=1):
            self.seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
            threading.Event().wait(0.002)
            return b""

        def close(self):
            pass

    port = NotingPort()
    transport = Transport("fake://nice", baudrate=172800, open_port=lambda url, baudrate: port, reader_nice=raised)
    transport.open()
    stop = threading.Event()

    class Quiet:
        def message(self, msg): pass
        def damaged(self): pass
        def reconnected(self): pass
        def idle(self): pass
        def ended(self, why): pass

    reader = threading.Thread(target=transport.run, args=(stop, Quiet()), daemon=True)
    reader.start()
    while not port.seen:
        threading.Event().wait(0.005)
    stop.set()
    reader.join(2)
    assert set(port.seen) == {raised}

    store = PartStore(tmp_path / "n.sqlite", "nice1")
    session = open_session(listen=["tcp/127.0.0.1:17431"])
    try:
        publisher = PartPublisher(session, "nice1", store, nice=raised).start()
        flusher = publisher._threads["flush"]
        for _ in range(200):                   # (the thread sets its own as it starts)
            if os.getpriority(os.PRIO_PROCESS, flusher.native_id) == raised:
                break
            threading.Event().wait(0.01)
        assert os.getpriority(os.PRIO_PROCESS, flusher.native_id) == raised
        publisher.close()
    finally:
        close_session(session)
        store.close()
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == own

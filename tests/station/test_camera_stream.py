"""A camera in its own process (edge/camera/stream.py, sim/camera_process.py): the stream carries every frame's
pixels, index, time and encoder exactly and in order; a clean end ends the frames, a camera process that dies or
goes silent, a message out of step and an index going back are camera faults with a message, never a silent end;
and the whole simulated station with its camera and MCU in another process measures the plant's parts."""

import os
import shutil
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from stripeline.edge.camera.base import CameraError
from stripeline.edge.camera.stream import HEADER, StreamSource, StreamWriter, encode_header
from stripeline.edge.daemon.capture import Capture
from stripeline.edge.daemon.faults import Faults
from stripeline.edge.daemon.health import Counters


def _frames(n, shape=(7, 11), seed=0):
    rng = np.random.default_rng(seed)
    return [(rng.integers(0, 256, shape, dtype=np.uint8), 3 * i + 1, 1_000_000 + 12_345 * i, 100 + 6 * i)
            for i in range(n)]


def _collect(source, stop=None, limit=None):
    stop = stop or threading.Event()
    out = []
    for frame in source.frames(stop):
        out.append(frame)
        if limit and len(out) >= limit:
            break
    return out


def test_frames_and_counts_arrive_exactly_and_in_order(tmp_path):
    sent = _frames(40) + [(np.full((5, 4, 3), 9, np.uint8), 200, 5_000_000, None)]   # and a colour frame
    writer = StreamWriter(tmp_path / "cam.sock", heartbeat_s=0.01)     # beats between frames, skipped
    source = StreamSource(tmp_path / "cam.sock", silence_s=5.0)
    got = []
    reader = threading.Thread(target=lambda: got.extend(_collect(source)))
    reader.start()
    assert writer.wait_connected(10)
    for image, index, t_us, encoder in sent:
        assert writer.send(image, index, t_us, encoder)
        time.sleep(0.002)
    writer.close(end=True)
    reader.join(10)
    assert not reader.is_alive()                     # the end message ended the frames
    assert len(got) == len(sent)
    for frame, (image, index, t_us, encoder) in zip(got, sent):
        assert frame.index == index and frame.t_us == t_us and frame.encoder == encoder
        assert frame.image.dtype == np.uint8 and np.array_equal(frame.image, image)
    # indices 1, 4, 7, ..., 118, then 200: the camera's own gaps are frames it lost, counted
    assert source.dropped == 39 * 2 + (200 - 118 - 1)
    assert source.received == len(sent)


SENDER = textwrap.dedent("""
    import os, sys, time
    import numpy as np
    from stripeline.edge.camera.stream import StreamWriter
    w = StreamWriter(sys.argv[1], heartbeat_s=0.05)
    assert w.wait_connected(20)
    for i in range(5):
        w.send(np.full((3, 3), i, np.uint8), i, 10 * i)
    time.sleep(0.2)
    os._exit(3)          # the camera process dies: no end message
""")


def test_a_camera_process_that_dies_is_a_camera_fault(tmp_path):
    path = tmp_path / "cam.sock"
    proc = subprocess.Popen([sys.executable, "-c", SENDER, str(path)])
    try:
        capture = Capture(StreamSource(path, connect_s=30), 100, Counters(), faults := Faults())
        runner = threading.Thread(target=capture.run, args=(threading.Event(),))
        runner.start()
        runner.join(60)
        assert not runner.is_alive()
        frames = []
        while (f := capture.frames.get(timeout=1)) is not None:
            frames.append(f)
    finally:
        proc.wait(30)
    assert proc.returncode == 3
    assert [f.index for f in frames] == list(range(5))
    assert [int(f.image[0, 0]) for f in frames] == list(range(5))
    texts = list(faults)
    assert any("camera" in t and "without its end message" in t and "died" in t for t in texts), texts


def test_a_silent_camera_is_a_fault(tmp_path):
    writer = StreamWriter(tmp_path / "cam.sock", heartbeat_s=1000.0)   # no heartbeats: a hung camera
    try:
        source = StreamSource(tmp_path / "cam.sock", silence_s=0.5)
        t = threading.Thread(target=lambda: (writer.wait_connected(10), writer.send(np.zeros((2, 2), np.uint8), 1, 0)))
        t.start()
        with pytest.raises(CameraError, match="nothing .*for 0.5 s"):
            _collect(source)
        t.join(5)
    finally:
        writer.close(end=False)


def test_heartbeats_keep_a_stopped_belt_camera_alive(tmp_path):
    writer = StreamWriter(tmp_path / "cam.sock", heartbeat_s=0.05)
    source = StreamSource(tmp_path / "cam.sock", silence_s=0.4)
    got, errors = [], []

    def read():
        try:
            got.extend(_collect(source))
        except CameraError as exc:
            errors.append(exc)
    reader = threading.Thread(target=read)
    reader.start()
    assert writer.wait_connected(10)
    time.sleep(1.5)                        # no frames for longer than silence_s: the beats say it lives
    writer.send(np.ones((2, 2), np.uint8), 1, 0)
    writer.close(end=True)
    reader.join(10)
    assert not errors and [f.index for f in got] == [1]


@pytest.mark.parametrize("raw, match", [
    (b"JUNK" + bytes(HEADER.size - 4), "bad message start"),
    (encode_header(7), "unknown message kind 7"),
    (encode_header(1, index=1, shape=(0, 5)), "is 0x5x1"),
    (encode_header(1, index=1, shape=(4, 4), channels=2), "1 or 3 channels"),
    (encode_header(1, index=5, shape=(1, 1)) + b"\x00" + encode_header(1, index=5, shape=(1, 1)) + b"\x00",
     "frame index 5 after 5"),
    (encode_header(1, index=1, shape=(2, 2)) + b"\x00", "closed without its end message after 0 frames"),
])
def test_bad_messages_are_camera_faults_that_say_what(tmp_path, raw, match):
    writer = StreamWriter(tmp_path / "cam.sock", heartbeat_s=1000.0)
    try:
        source = StreamSource(tmp_path / "cam.sock", silence_s=5.0)
        t = threading.Thread(target=lambda: (writer.wait_connected(10), writer._write((raw,)), writer.close(end=False)))
        t.start()
        with pytest.raises(CameraError, match=match):
            _collect(source)
        t.join(5)
    finally:
        writer.close(end=False)


def test_no_camera_process_is_a_fault_within_the_connect_time(tmp_path):
    with pytest.raises(CameraError, match="cannot connect .*within 0.3 s: is the camera process running"):
        _collect(StreamSource(tmp_path / "none.sock", connect_s=0.3))


@pytest.mark.hil
@pytest.mark.skipif(shutil.which("s51") is None, reason="s51 not installed (make setup installs sdcc-ucsim)")
def test_the_station_with_its_camera_and_mcu_in_another_process(tmp_path):
    """The demo station split as a real one is: every frame the camera process sent is taken by the daemon in
    order, the parts whose tails crossed the laser come out with the renderer's truth classes; killing the camera
    process is a camera fault at the daemon."""
    from stripeline.sim.demo import DemoGeometry, DemoRun, DemoScene

    scene = DemoScene(seed=5, geometry=DemoGeometry(speed_mm_s=45.0))
    got = []
    with DemoRun(scene, tmp_path, realtime=True, listen=["tcp/127.0.0.1:17511"], camera_process=True,
                 wait_for_camera=True, on_part=lambda r: got.append(r.record)) as demo:
        assert demo.mcu is None and demo.camera.alive and demo.camera.pid != os.getpid()
        # a terminal's Ctrl-C is the daemon's (it stops the belt), not the camera process's: ignored there
        ignored = int(Path(f"/proc/{demo.camera.pid}/status").read_text().split("SigIgn:")[1].split()[0], 16)
        assert ignored & (1 << (2 - 1))           # SIGINT = 2
        deadline = time.monotonic() + 90
        while len(got) < 4 and time.monotonic() < deadline:
            time.sleep(0.2)
        daemon = demo.station.daemon
        frames_seen = daemon.counters.frames_captured
        demo.camera.kill()
        deadline = time.monotonic() + 20
        while not any("camera" in t for t in daemon.faults) and time.monotonic() < deadline:
            time.sleep(0.1)
        texts = list(daemon.faults)
    assert len(got) >= 4, texts
    assert any("camera" in t and "died" in t for t in texts), texts
    assert demo.source.dropped == 0 and frames_seen > 100
    for rec in got:
        i = int(np.argmin([abs(s.y_mm - rec["centre_count"] / scene.counts_per_mm) for s in scene.specs]))
        assert rec["class"] == scene.truth[i]["class"], (rec, scene.truth[i])


def test_a_station_config_names_a_stream_camera(tmp_path):
    """`[camera] source = "stream"` (and the colour head's) opens the camera process's socket; without its path
    the message says what is missing."""
    from stripeline.edge.camera import open_colour_source, open_source
    from stripeline.edge.daemon.config import StationConfig

    cfg = StationConfig.from_dict({"station": "s1", "zenoh": {"token": "0123456789abcdef"},
                                   "camera": {"source": "stream", "path": str(tmp_path / "laser.sock")}})
    source = open_source(cfg.camera)
    assert isinstance(source, StreamSource) and source.path == str(tmp_path / "laser.sock") and source.hardware_triggered
    assert isinstance(open_colour_source({"source": "stream", "path": str(tmp_path / "c.sock")}), StreamSource)
    with pytest.raises(CameraError, match=r'camera.source = "stream" needs camera.path'):
        open_source({"source": "stream"})
    with pytest.raises(CameraError, match="CAPTURE"):
        open_colour_source({"source": "stream", "path": "x", "hardware_triggered": False})

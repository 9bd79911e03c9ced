"""The capture stage: a recording read flat out waits for processing (drops nothing); a live source drops, counted."""

import threading
import time

import numpy as np

from stripeline.edge.camera.memory import MemorySource
from stripeline.edge.camera.replay import RecordingSource
from stripeline.edge.daemon.capture import Capture
from stripeline.edge.daemon.faults import Faults
from stripeline.edge.daemon.health import Counters
from stripeline.edge.recording import RecordingWriter

N = 40


def _recording(root):
    with RecordingWriter(root, frame_format="npy") as w:
        for i in range(N):
            w.write(np.full((8, 12), i, np.uint8), 1000 * i, 10 * i)
    return root


def _drain_slowly(capture, got, delay=0.005):
    while True:
        frame = capture.frames.get()
        if frame is None:
            return
        got.append(frame)
        time.sleep(delay)               # processing slower than the reader


def test_a_fast_replay_into_a_tiny_queue_drops_nothing(tmp_path):
    source = RecordingSource(_recording(tmp_path / "rec"), pace="fast")
    assert source.live is False and RecordingSource(tmp_path / "rec").live is True
    capture = Capture(source, 2, Counters(), Faults())
    got = []
    consumer = threading.Thread(target=_drain_slowly, args=(capture, got))
    consumer.start()
    capture.run(threading.Event())
    consumer.join(timeout=30)
    assert capture.counters.dropped_capture == 0 and capture.counters.frames_captured == N
    assert [f.encoder for f in got] == [10 * i for i in range(N)]
    assert [int(f.image[0, 0]) for f in got] == list(range(N))


def test_a_live_source_into_a_tiny_queue_drops_and_counts():
    frames = [(np.zeros((4, 4), np.uint8), 1000 * i, i) for i in range(N)]
    source = MemorySource(frames)
    assert source.live is True
    capture = Capture(source, 2, Counters(), Faults())
    done = threading.Thread(target=capture.run, args=(threading.Event(),))
    done.start()
    time.sleep(0.2)
    got = []
    _drain_slowly(capture, got, delay=0)
    done.join(timeout=10)
    assert capture.counters.dropped_capture == N - len(got) > 0


def test_a_waiting_replay_gives_up_when_stopped(tmp_path):
    source = RecordingSource(_recording(tmp_path / "rec"), pace="fast")
    capture = Capture(source, 2, Counters(), Faults())
    stop = threading.Event()
    runner = threading.Thread(target=capture.run, args=(stop,))
    runner.start()
    time.sleep(0.3)                     # the queue is full, the reader waits for room
    assert runner.is_alive() and capture.counters.frames_captured == 3
    stop.set()
    got = []
    _drain_slowly(capture, got, delay=0)
    runner.join(timeout=10)
    assert not runner.is_alive()
    # nothing was read after the stop; the frame waiting then is either queued or counted as dropped
    assert capture.counters.frames_captured == 3
    assert len(got) + capture.counters.dropped_capture == 3 and len(got) >= 2

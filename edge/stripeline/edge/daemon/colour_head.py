"""The colour head in the daemon: its frames paired to CAPTURE counts and reconstructed in threads of their own."""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..camera.base import Frame
from ..errors import StripelineError
from .pairing import TriggerPairer
from .ports import Camera

log = logging.getLogger(__name__)

MAX_CLOUD_POINTS = 5000     # the cloud published per part (proto/zenoh.md colour/cloud): enough to look at


@dataclass
class ColourShot:
    """One colour shot's result. `measurements` is the recipe applied to the colour head's height map (the six
    measurements, class, decision, failed_limits), or None when the shot saw no part: `reason` says why."""

    capture_count: int
    measurements: dict | None
    reason: str | None = None
    points: int = 0
    process_ms: float = 0.0
    heightmap: np.ndarray | None = None      # float32, on the laser map's grid
    hm_meta: dict | None = None              # pitch_mm, origin_mm, units, frame
    cloud: np.ndarray | None = None          # N x 3 float32, belt-fixed map frame, decimated
    arrived: float = field(default_factory=time.monotonic)


# reconstruct(colour image, capture count) -> ColourShot (stripeline.edge.colour via station.colour_reconstructor)
Reconstruct = Callable[[np.ndarray, int], ColourShot]


def decimate(cloud: np.ndarray, max_points: int = MAX_CLOUD_POINTS) -> np.ndarray:
    """Every k-th point so that at most `max_points` remain (evenly over the shot, not the first ones)."""
    cloud = np.asarray(cloud, dtype=np.float32).reshape(-1, 3)
    step = max(1, -(-len(cloud) // max_points))
    return np.ascontiguousarray(cloud[::step][:max_points])


class ColourHead:
    """The colour camera's frames into a bounded queue (thread `edge-colour-capture`), each paired with the
    count of the CAPTURE that fired it (`on_capture`, from the MCU side; a recording's frames carry their
    count), reconstructed one at a time (thread `edge-colour-process`), results handed out by `take()`.

    Nothing here waits on the laser head, and the laser head never waits on this: a shot that finds the
    queue full (processing is behind by `queue_shots` shots) is dropped and counted (`dropped`), so the colour
    head never falls more than a shot or two behind the belt. A frame whose CAPTURE count does not come within
    PAIRING_WAIT_S is dropped (`unpaired`). Results wait in a bounded list for the joiner (`overflow`)."""

    PAIRING_WAIT_S = 2.0

    def __init__(self, source: Camera, reconstruct: Reconstruct, *, queue_shots: int = 1, keep: int = 64,
                 record: Callable[[np.ndarray, int, int], int] | None = None) -> None:
        self.source = source
        self.reconstruct = reconstruct
        self.record = record     # RecordingWriter.write_colour(image, t_us, count) when recording, else None
        self.captures = TriggerPairer()
        self._frames: queue.Queue[Frame | None] = queue.Queue(maxsize=queue_shots)
        self._results: collections.deque[ColourShot] = collections.deque()
        self._keep = keep
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._stop_event: threading.Event | None = None
        self.frames = 0          # colour frames taken from the camera
        self.shots = 0           # shots reconstructed (a result, measured or not)
        self.measured = 0        # shots that measured a part
        self.dropped = 0         # frames dropped: the processing queue was full
        self.unpaired = 0        # frames whose CAPTURE count never came
        self.failed = 0          # shots the reconstruction raised on
        self.overflow = 0        # results nobody took (the joiner is not running)
        self.captures_seen = 0
        self.missed = 0          # parts the MCU reported it could not fire for (CAPTURE missed)
        self.last_count: int | None = None   # the newest capture count processed (the joiner's progress mark)
        self.exhausted = threading.Event()   # the source ran out (a recording's end) and every frame is done
        self.cpu_s = 0.0
        self.last_process_ms = 0.0
        self.max_process_ms = 0.0
        self.faults: list[str] = []          # new fault texts for the daemon (taken with take_faults)

    # ---- events ----

    def on_capture(self, number: int, count: int) -> None:
        """The MCU fired the colour head's trigger `number` at encoder `count` (the CAPTURE event)."""
        self.captures.add_trigger(number, count)
        self.captures_seen += 1

    def on_capture_missed(self, count: int, reason: str) -> None:
        """The MCU did not fire for the part due at `count`: that part's shot is a result with no measurement."""
        self.missed += 1
        self._add(ColourShot(int(count), None, f"colour head: the MCU did not fire its trigger ({reason})"))

    # ---- threads ----

    @property
    def stopping(self) -> bool:
        """The station is stopping (its threads were told to end): an ended source is no fault then."""
        return self._stop_event is not None and self._stop_event.is_set()

    def start(self, stop: threading.Event) -> "ColourHead":
        self._stop_event = stop
        for name, target in (("capture", self._capture), ("process", self._process)):
            t = threading.Thread(target=target, args=(stop,), name=f"edge-colour-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def join(self, timeout: float = 5.0) -> None:
        for t in self._threads:
            t.join(timeout)

    def _capture(self, stop: threading.Event) -> None:
        live = bool(getattr(self.source, "live", True))
        try:
            for frame in self.source.frames(stop):
                frame.received_us = time.monotonic_ns() // 1000
                self.frames += 1
                if not live:           # a recording read flat out waits for processing: nothing lost
                    while not stop.is_set():
                        try:
                            self._frames.put(frame, timeout=0.1)
                            break
                        except queue.Full:
                            continue
                    continue
                try:
                    self._frames.put_nowait(frame)
                except queue.Full:
                    self.dropped += 1
                    self._fault("colour head: shots dropped, its processing is behind the belt (counter "
                                "colour_dropped); those parts are published with the colour head missing")
        except StripelineError as exc:
            self._fault(f"colour camera: {exc}")
            log.error("colour camera stopped: %s", exc)
        finally:
            while True:
                try:
                    self._frames.put(None, timeout=0.5)
                    break
                except queue.Full:
                    if stop.is_set():
                        break

    def _process(self, stop: threading.Event) -> None:
        try:
            while not stop.is_set():
                try:
                    frame = self._frames.get(timeout=0.05)
                except queue.Empty:
                    continue
                if frame is None:
                    break
                count = self._count_of(frame, stop)
                if count is None:
                    self.unpaired += 1
                    self._fault("colour head: frames dropped, no CAPTURE count came for them (counter "
                                "colour_unpaired); check the MCU link and the colour trigger wiring")
                    continue
                if self.record is not None:
                    try:
                        self.record(frame.image, frame.t_us, count)
                    except StripelineError as exc:
                        self._fault(f"recording the colour head: {exc}")
                self._reconstruct(frame, count)
        finally:
            self.exhausted.set()

    def _count_of(self, frame: Frame, stop: threading.Event) -> int | None:
        if frame.encoder is not None:
            return int(frame.encoder)
        end = time.monotonic() + self.PAIRING_WAIT_S
        while True:
            count = self.captures.encoder_for(frame.index, frame.t_us)
            if count is not None or time.monotonic() >= end or stop.is_set():
                return count
            time.sleep(0.005)

    def _reconstruct(self, frame: Frame, count: int) -> None:
        t0 = time.perf_counter()
        try:
            shot = self.reconstruct(frame.image, count)
        except (StripelineError, ValueError) as exc:
            self.failed += 1
            shot = ColourShot(count, None, f"colour head: the shot could not be reconstructed ({exc})")
            self._fault(f"colour head: reconstruction failed: {exc}")
        except Exception as exc:  # a bug on one shot must not end the colour head silently
            self.failed += 1
            log.exception("colour reconstruction failed")
            shot = ColourShot(count, None, f"colour head: internal error reconstructing the shot ({exc!r})")
            self._fault(f"colour head: processing error: {exc!r}")
        shot.process_ms = (time.perf_counter() - t0) * 1000.0
        shot.arrived = time.monotonic()
        if shot.cloud is not None:
            shot.cloud = decimate(shot.cloud)
        self.cpu_s = time.thread_time()
        self.last_process_ms = shot.process_ms
        self.max_process_ms = max(self.max_process_ms, shot.process_ms)
        self.shots += 1
        self.measured += shot.measurements is not None
        self._add(shot)

    def _add(self, shot: ColourShot) -> None:
        count = shot.capture_count
        with self._lock:
            if len(self._results) >= self._keep:
                self._results.popleft()
                self.overflow += 1
            self._results.append(shot)
            self.last_count = count if self.last_count is None else max(self.last_count, count)

    def _fault(self, text: str) -> None:
        with self._lock:
            if len(self.faults) < 16:
                self.faults.append(text)

    # ---- out ----

    def take(self) -> list[ColourShot]:
        """The shots reconstructed since the last call, in capture order."""
        with self._lock:
            out = sorted(self._results, key=lambda s: s.capture_count)
            self._results.clear()
        return out

    def take_faults(self) -> list[str]:
        with self._lock:
            out, self.faults = self.faults, []
        return out

    @property
    def backlog(self) -> int:
        """Frames taken but not yet reconstructed (and the source's own)."""
        return self._frames.qsize() + self.source.backlog

    def tallies(self) -> dict:
        """The colour head's counters for status (proto/zenoh.md)."""
        return {"colour_frames": self.frames, "colour_shots": self.shots, "colour_measured": self.measured,
                "colour_dropped": self.dropped + self.source.dropped, "colour_unpaired": self.unpaired,
                "colour_failed": self.failed, "colour_overflow": self.overflow,
                "colour_captures": self.captures_seen, "colour_captures_missed": self.missed, "colour_cpu_s": round(self.cpu_s, 2),
                "colour_last_ms": round(self.last_process_ms, 1), "colour_max_ms": round(self.max_process_ms, 1)}

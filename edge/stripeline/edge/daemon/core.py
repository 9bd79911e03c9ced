"""The edge daemon's running core: capture and processing threads, MCU events, cut/measure/store/publish/reject."""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from dataclasses import dataclass, field

from ..errors import StripelineError
from ..camera import CameraSource, Frame
from .pairing import CountInterpolator, TriggerPairer
from .tracker import PartTracker, PartWindow

log = logging.getLogger(__name__)


@dataclass
class Counters:
    """Health counters: published in status, shown on the dashboards. Nothing is dropped without a count."""
    frames_captured: int = 0
    dropped_capture: int = 0       # frames the camera or capture stage lost (processing queue full, trigger overrun)
    dropped_processing: int = 0    # frames processing discarded (no encoder count for them, pipeline error)
    trigger_gaps: int = 0
    serial_errors: int = 0
    frames_processed: int = 0
    parts: int = 0
    rejects_scheduled: int = 0
    empty_windows: int = 0         # gate windows with nothing above the height threshold under the laser
    rejects_late: int = 0          # a failing part cut too late for its reject count: raise reject_offset
    max_latency_ms: float = 0.0    # frame that closed a part's window -> part stored and handed to Zenoh
    last_latency_ms: float = 0.0
    cpu_processing_s: float = 0.0  # CPU time of the processing thread (pipeline, store, cut)
    cpu_capture_s: float = 0.0     # CPU time of the capture thread (camera read/decode; the renderer in the demo)


class DaemonError(StripelineError):
    """The daemon cannot run as configured; the message says what to change."""


@dataclass
class PartResult:
    window: PartWindow
    record: dict
    latency_ms: float
    reject_at: int | None


class EdgeDaemon:
    """Runs one station. Collaborators are passed in so the same core runs on hardware, recordings and the sim:

    - `source`: a CameraSource; frames without an encoder count are paired via the MCU (trigger or timestamps)
    - `pipeline`: `.add_frame(image, encoder)` -> profile or None; `.cut(start, end)` -> (measurements, patch,
      hm_meta) or None; `.reload(recipe_path)`
    - `mcu`: the MCU driver adapter (see link_adapter.py) or None for pure replay; it calls back on_trigger,
      on_gate, on_fault, on_status
    - `store`, `publisher`: the part store and the StationPublisher (`notify()` after each stored part)
    """

    def __init__(self, config, source: CameraSource, pipeline, store, publisher=None, mcu=None,
                 mm_per_count: float = 1.0, recorder=None, on_part=None) -> None:
        self.config = config
        self.source = source
        self.pipeline = pipeline
        self.store = store
        self.publisher = publisher
        self.mcu = mcu
        self.mm_per_count = mm_per_count
        self.recorder = recorder
        self.on_part = on_part
        self.counters = Counters()
        self.faults: list[str] = []
        self.pairer = TriggerPairer()
        self.interp = CountInterpolator()
        # with an MCU the entry gate opens windows; without one (a replay) the laser's own profiles do
        self.virtual_gates = mcu is None
        self.padding = max(config.padding, getattr(pipeline, "min_padding_counts", 0))
        self.ready_delay = getattr(pipeline, "ready_delay_counts", 0)
        self.tracker = PartTracker(0 if self.virtual_gates else config.gate_to_laser, self.padding)
        self._seen_high: list[list[int]] = []   # virtual gates: [first, last, clear run] of each part being seen
        self._clear_runs: dict = {}              # waiting window -> [profiles in a row that saw it clear]
        self._frames: queue.Queue = queue.Queue(maxsize=config.queue_frames)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._speed = collections.deque(maxlen=64)    # (t_s, count) for the belt speed
        self._last_encoder = 0
        self._last_processed = 0
        self._beat = time.monotonic()
        self.running = False
        self.finished = threading.Event()      # the source ran out (a recording replayed to its end)
        self.results: list[PartResult] = []

    # ---- lifecycle ----

    def start(self) -> "EdgeDaemon":
        self._spawn("capture", self._capture_loop)
        self._spawn("process", self._process_loop)
        if self.mcu is not None:
            self.mcu.attach(self)
        self.running = True
        return self

    def drain(self, timeout: float = 10.0) -> bool:
        """Wait until every frame taken so far has been processed (tests, and a clean end of a session)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            c = self.counters
            if self.source.backlog == 0 and c.frames_captured == (
                    c.dropped_capture + c.frames_processed + c.dropped_processing):
                return True
            time.sleep(0.01)
        return False

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self.mcu is not None:
            self.mcu.detach()
        for t in self._threads:
            t.join(timeout)
        self.source.close()

    def _spawn(self, name, target) -> None:
        t = threading.Thread(target=target, name=f"edge-{name}", daemon=True)
        t.start()
        self._threads.append(t)

    # ---- MCU events (called from the link's thread) ----

    def on_trigger(self, number: int, encoder: int) -> None:
        self.pairer.add_trigger(number, encoder)
        self.counters.trigger_gaps = self.pairer.trigger_gaps
        self._note_count(time.monotonic(), encoder)

    def on_gate(self, blocked: bool, count: int) -> None:
        with self._lock:
            self.tracker.on_gate(blocked, count)

    def on_count(self, t_us: int, count: int) -> None:
        """A timestamped count (status telemetry) for free-running cameras and the belt speed."""
        self.interp.add_sample(t_us, count)
        self._note_count(t_us / 1e6, count)

    def on_fault(self, text: str) -> None:
        with self._lock:
            if text not in self.faults:
                self.faults.append(text)

    def clear_faults(self) -> None:
        with self._lock:
            self.faults.clear()

    def on_serial_error(self, n: int = 1) -> None:
        self.counters.serial_errors += n

    def _note_count(self, t_s: float, count: int) -> None:
        with self._lock:
            if not self._speed or t_s > self._speed[-1][0]:
                self._speed.append((t_s, int(count)))
            self._last_encoder = max(self._last_encoder, int(count))

    @property
    def belt_speed_mm_s(self) -> float:
        with self._lock:
            pts = [p for p in self._speed if p[0] >= self._speed[-1][0] - 1.0] if self._speed else []
        if len(pts) < 2 or pts[-1][0] <= pts[0][0]:
            return 0.0
        return (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0]) * self.mm_per_count

    # ---- capture ----

    def _capture_loop(self) -> None:
        try:
            for frame in self.source.frames(self._stop):
                frame.received_us = time.monotonic_ns() // 1000
                self.counters.frames_captured += 1
                self.counters.cpu_capture_s = time.thread_time()
                try:
                    self._frames.put_nowait(frame)
                except queue.Full:
                    # processing is behind: drop here, visibly, rather than queue without bound
                    self.counters.dropped_capture += 1
        except StripelineError as exc:
            self.on_fault(f"camera: {exc}")
            log.error("camera stopped: %s", exc)
        finally:
            self._frames.put(None)   # end marker: processing drains what was captured, then finishes

    # ---- processing ----

    def _encoder_of(self, frame: Frame) -> int | None:
        if frame.encoder is not None:
            return frame.encoder
        if self.source.hardware_triggered:
            return self.pairer.encoder_for(frame.index)
        value = self.interp.count_at(frame.t_us)
        return None if value is None else int(value)

    STALL_S = 3.0   # a processing loop silent this long is hung (a slow first cut on a busy machine is not)

    def healthy(self) -> bool:
        """The processing thread is alive and went round its loop within STALL_S (the heartbeat to the MCU
        depends on it: a hung daemon must stop the belt)."""
        t = self._threads[1] if len(self._threads) > 1 else None
        return t is not None and t.is_alive() and time.monotonic() - self._beat < self.STALL_S

    def _process_loop(self) -> None:
        waiting: collections.deque = collections.deque()   # frames whose trigger report has not arrived yet
        while True:
            self._beat = time.monotonic()
            try:
                frame = self._frames.get(timeout=0.05)
            except queue.Empty:
                frame = False
            if frame is None:
                self._drain(waiting, final=True)
                break
            if frame is not False:
                waiting.append((frame, time.monotonic()))
            try:
                self._drain(waiting)
            except Exception as exc:  # a bug on one frame or part must not stop the station silently
                text = f"processing error: {exc!r}"
                if text not in self.faults:      # the traceback once per distinct error, then only counted
                    log.exception("processing failed")
                self.counters.dropped_processing += 1
                self.on_fault(text)
            if self._stop.is_set() and self._frames.empty():
                break
        if not self._stop.is_set():
            # the source ran out (a recording's end): nothing more will come, so cut what was seen
            with self._lock:
                for w in self._seen_high:
                    self.tracker.on_gate(True, w[0])
                    self.tracker.on_gate(False, w[1])
                self._seen_high = []
            self._cut_ready(10**15 + self.ready_delay)
        self.finished.set()

    def _drain(self, waiting, final: bool = False) -> None:
        # the MCU's trigger report trails the image by a few ms over serial, more when a line error makes the
        # link ask again (retries take up to ~1.5 s): wait up to 2 s before counting the frame as unpaired
        while waiting:
            frame, arrived = waiting[0]
            encoder = self._encoder_of(frame)
            if encoder is None and not final and time.monotonic() - arrived < 2.0:
                return
            waiting.popleft()
            if encoder is None:
                self.counters.dropped_processing += 1
                continue
            self._process(frame, encoder)

    def _process(self, frame: Frame, encoder: int) -> None:
        if self.recorder is not None:
            self.recorder.write(frame.image, frame.t_us, encoder)
        try:
            profile = self.pipeline.add_frame(frame.image, encoder)
        except (StripelineError, ValueError) as exc:
            self.counters.dropped_processing += 1
            self.on_fault(f"pipeline: {exc}")
            return
        self.counters.frames_processed += 1
        self.counters.cpu_processing_s = time.thread_time()
        self._last_processed = max(self._last_processed, encoder)
        if profile is not None and self.publisher is not None and self.counters.frames_processed % 8 == 0:
            self.publisher.publish_profile(encoder, self.pipeline.live(profile))   # live view, decimated; may drop
        if self.virtual_gates and profile is not None:
            self._virtual_gate(encoder, profile)
        self._cut_ready(encoder, frame.received_us, profile)
        if self.counters.frames_processed % 64 == 0 and hasattr(self.pipeline, "forget_before"):
            self.pipeline.forget_before(self._needed_from(encoder))

    def _virtual_gate(self, encoder: int, profile) -> None:
        """A replay has no IR gate: profiles that see something above the threshold make the parts; a part's
        window is where its high points lie on the belt (in counts; belt-fixed, so two parts never blur). A
        window closes once the sheet no longer sees anything on it (a shadowed stretch does not split it)."""
        for lo, hi in self.pipeline.part_spans(profile, self.padding):
            for w in self._seen_high:
                if lo <= w[1] + self.padding and hi >= w[0] - self.padding:
                    w[0], w[1] = min(w[0], lo), max(w[1], hi)
                    w[2] = 0
                    break
            else:
                self._seen_high.append([lo, hi, 0])
        for w in list(self._seen_high):
            if self._sheet_clear(w, encoder, w[0] - self.padding, w[1] + self.padding, profile):
                self._seen_high.remove(w)
                with self._lock:
                    self.tracker.on_gate(True, w[0])
                    self.tracker.on_gate(False, w[1])

    def _sheet_clear(self, state: list, encoder: int, start: int, end: int, profile) -> bool:
        """Has the laser sheet left this stretch of belt? Where the sheet lights tops ahead of their feet, once
        its foot is past `end` and two profiles in a row see nothing above the threshold there. Where tops are
        lit later, or for stand-in pipelines, only after `ready_delay` counts more (the tallest part the
        station takes, leaning sheet)."""
        if encoder - self.ready_delay >= end:
            return True
        if getattr(self.pipeline, "tops_lit_later", True):
            return False     # a top may still be lit after its foot: only the hard bound is safe
        if encoder <= end or profile is None or not self.pipeline.clear_of(profile, start, end):
            state[-1] = 0
            return False
        state[-1] += 1
        return state[-1] >= 2

    def _needed_from(self, encoder: int) -> int:
        with self._lock:
            starts = [w.start for w in self.tracker.waiting]
            if self.tracker.open_since is not None:
                starts.append(self.tracker.open_since + self.tracker.gate_to_laser - self.padding)
            starts += [w[0] - self.padding for w in self._seen_high]
        return min(starts + [encoder - self.padding - self.tracker.gate_to_laser])

    def _cut_ready(self, encoder: int, t_us: int | None = None, profile=None) -> None:
        with self._lock:
            windows = []
            for w in self.tracker.waiting:
                state = self._clear_runs.setdefault(w, [0])
                if self._sheet_clear(state, encoder, w.start, w.end, profile):
                    windows.append(w)
                    self.tracker.take(w)
                    self._clear_runs.pop(w, None)
        for window in windows:
            self._finish_part(window, t_us)
        if windows:
            self.counters.cpu_processing_s = time.thread_time()

    def _finish_part(self, window: PartWindow, closed_t_us: int | None) -> None:
        cuts = self.pipeline.cut(window.start, window.end)
        if not cuts:
            # the gates saw something the laser did not (below the height threshold): not a part
            self.counters.empty_windows += 1
            return
        for measurements, patch, hm_meta in cuts:
            self._finish_one(window, measurements, patch, hm_meta, closed_t_us)

    def _finish_one(self, window: PartWindow, measurements: dict, patch, hm_meta: dict, closed_t_us) -> None:
        measurements = dict(measurements)
        measurements.update(encoder_start=window.start, encoder_end=window.end,
                            gate_in=window.gate_in, gate_out=window.gate_out)
        reject_at = None
        if measurements.get("decision") != "pass":
            # the part's own centre at the laser (several parts may share one gate window)
            centre = int(measurements.get("centre_count", window.centre))
            reject_at = centre + self.config.reject_offset
            measurements["reject_at"] = reject_at
        stored = self.store.add(measurements, patch, hm_meta)      # stored before it is published
        if self.publisher is not None:
            self.publisher.notify()
        latency_ms = 0.0
        if closed_t_us is not None:
            latency_ms = (time.monotonic_ns() // 1000 - closed_t_us) / 1000.0
        self.counters.parts += 1
        self.counters.last_latency_ms = latency_ms
        self.counters.max_latency_ms = max(self.counters.max_latency_ms, latency_ms)
        if reject_at is not None and self.mcu is not None:
            if self._last_encoder >= reject_at:
                self.counters.rejects_late += 1
                self.on_fault(f"reject for part {stored.part_id} too late (count {reject_at} already passed); "
                              f"increase mcu.reject_offset or move the diverter downstream")
            else:
                self.mcu.schedule_reject(reject_at)
                self.counters.rejects_scheduled += 1
        result = PartResult(window, stored.record, latency_ms, reject_at)
        self.results.append(result)
        if self.on_part is not None:
            self.on_part(result)

    # ---- status & commands ----

    def status(self) -> dict:
        c = self.counters
        return {"running": self.running, "belt_speed_mm_s": round(self.belt_speed_mm_s, 2),
                "encoder": self._last_encoder, "queue": self._frames.qsize(),
                "counters": {k: (round(v, 2) if isinstance(v, float) else v) for k, v in c.__dict__.items()}
                | {"dropped_capture": c.dropped_capture + getattr(self.source, "dropped", 0)},
                "faults": list(self.faults), "camera": self.source.info, "camera_warnings": list(self.source.warnings),
                "mcu": self.mcu.info() if self.mcu is not None else None}

    def cmd_start(self, request: dict) -> dict:
        if self.mcu is None:
            raise DaemonError("this station has no MCU link (replay): nothing to start")
        self.mcu.motor(True)
        self.clear_faults()
        self.running = True
        return {"running": True}

    def cmd_stop(self, request: dict) -> dict:
        if self.mcu is None:
            raise DaemonError("this station has no MCU link (replay): nothing to stop")
        self.mcu.motor(False)
        self.running = False
        return {"running": False}

    def cmd_recipe(self, request: dict) -> dict:
        path = request.get("recipe")
        if not path:
            raise DaemonError("cmd/recipe needs {\"recipe\": \"path/to/recipe.toml\"} (a path on the station)")
        self.pipeline.reload(path)
        return {"recipe": str(path)}

"""The edge daemon: wires capture, processing, part finishing, health and commands, and owns their threads."""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from . import memory
from .capture import Capture
from .config import StationConfig
from .control import Controls
from .faults import Faults
from .finish import OnPart, PartFinisher, PartResult
from .heads import HeadJoiner
from .health import Belt, Counters
from .journal import Journal, run as run_journal
from .pairing import FrameCounts
from .ports import Camera, Mcu, PartSink, Pipeline, Recorder, Store
from .processing import Processor
from .windows import PartWindows

if TYPE_CHECKING:
    from .colour_head import ColourHead


class EdgeDaemon:
    """Runs one station. Its collaborators (typed in ports.py) are passed in, so the same daemon runs on
    hardware, recordings and the sim: `source` gives frames; `pipeline` turns them into measured parts;
    `store` keeps each part before `publisher` sends it; `mcu` (None for a replay: the laser's own profiles
    then open the windows) gets the rejects and calls back on_trigger, on_gate, on_count, on_fault;
    `recorder` (None: not recording) saves every processed frame; `on_part` sees each result.

    Threads `edge-capture` and `edge-process`; `controls` (start, stop, recipe) run in the caller's."""

    STALL_S = 3.0   # a processing loop silent this long is hung (a slow first cut on a busy machine is not)
    FAULT_LOG_EVERY_S = 30.0   # the faults' details (counts, times) go out on a change, else this often
    # glibc keeps the pages freed in each thread's arena (numpy temporaries of the capture, processing and
    # sensor-view threads, zenoh's and sqlite's buffers): trimmed this often, the RSS shown in status
    MEMORY_EVERY_S = 30.0
    # the newest results kept in memory (tests, benches; every part is in the store): ~4 KB each, so 1000 took
    # the demo's half hour to fill, an RSS climb of ~8 MiB/h all that time, read as a leak by a soak
    RESULTS_KEEP = 100

    def __init__(self, config: StationConfig, source: Camera, pipeline: Pipeline, store: Store,
                 publisher: PartSink | None = None, mcu: Mcu | None = None, mm_per_count: float = 1.0,
                 recorder: Recorder | None = None, on_part: OnPart | None = None,
                 colour: "ColourHead | None" = None) -> None:
        self.source = source
        self.colour = colour        # the colour head (issue 14), None: a laser-only station
        self.mcu = mcu
        self.counters = Counters()
        self.faults = Faults()
        self.belt = Belt(mm_per_count)
        self.counts = FrameCounts(source.hardware_triggered)
        self.windows = PartWindows(pipeline, virtual=mcu is None, gate_to_laser=config.gate_to_laser,
                                   padding=config.padding, faults=self.faults)
        self.capture = Capture(source, config.queue_frames, self.counters, self.faults)
        self.joiner = None
        if colour is not None:
            self.joiner = self._joiner(config, pipeline, mcu, mm_per_count)
        self.finisher = PartFinisher(pipeline, store, publisher, mcu, config.reject_offset, self.counters,
                                     self.faults, self.belt, on_part, keep=self.RESULTS_KEEP, colour=colour,
                                     joiner=self.joiner, reject_async=True)
        self.processor = Processor(self.capture.frames, self.counts, pipeline, self.windows, self.finisher,
                                   self.counters, self.faults, publisher, recorder,
                                   source_dropped=lambda: source.dropped, nice=config.processing_nice,
                                   max_window_counts=int(config.max_part_mm / mm_per_count) + 2 * self.windows.padding)
        self.controls = Controls(mcu, pipeline, self.faults)
        self._stop = threading.Event()
        self._threads: dict[str, threading.Thread] = {}
        self.finished = threading.Event()      # the source ran out (a recording replayed to its end)
        self.store = store
        self._fault_log_sent = (-1, 0.0)       # (faults.version, monotonic time) of the last details sent

    def _joiner(self, config: StationConfig, pipeline: Pipeline, mcu: Mcu | None, mm_per_count: float) -> HeadJoiner:
        """The join of the two heads' results: the colour head fires `gate_to_head` counts after the entry gate,
        so `gate_to_head - gate_to_laser` counts after the laser line."""
        c = config.colour
        return HeadJoiner(
            pipeline.head_settings, c["gate_to_head"] - config.gate_to_laser,
            match_counts=max(1, int(round(c["match_mm"] / mm_per_count))),
            settle_counts=int(config.max_part_mm / mm_per_count) + pipeline.ready_delay_counts,
            progress=lambda: (self.belt.encoder if mcu is not None else None, self.processor.last_encoder,
                              self.colour.last_count, self.colour.exhausted.is_set()),
            wait_s=c["wait_s"], max_wait_s=c["max_wait_s"], timed=bool(getattr(self.colour.source, "live", True)))

    # ---- lifecycle ----

    def start(self) -> "EdgeDaemon":
        self._spawn("capture", self.capture.run)
        self._spawn("process", self._process)
        self._spawn("memory", self._memory)
        if self.colour is not None:
            self.colour.start(self._stop)
        if self.mcu is not None:
            self.mcu.attach(self)
            if getattr(self.store, "path", None) is not None:
                # the parts on their way, for the daemon after a kill (and what the one before left: journal.py)
                journal = Journal(Path(f"{self.store.path}.journal.json"))
                self._spawn("journal", lambda stop: run_journal(journal, self, stop))
        self.controls.running = True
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
        for t in self._threads.values():
            t.join(timeout)
        self.source.close()
        if self.colour is not None:
            self.colour.join(timeout)
            self.colour.source.close()
            if "process" in self._threads and not self._threads["process"].is_alive():
                self.finisher.join(final=True)      # parts still waiting for a shot go out, colour missing

    def _spawn(self, name: str, target) -> None:
        t = threading.Thread(target=target, args=(self._stop,), name=f"edge-{name}", daemon=True)
        t.start()
        self._threads[name] = t

    def _memory(self, stop: threading.Event) -> None:
        """Every MEMORY_EVERY_S: free heap pages back to the system (memory.trim), the RSS into the counters."""
        while True:
            t0 = time.perf_counter()
            if memory.trim():
                self.counters.memory_trimmed += 1
            # (trimming holds each arena's lock in turn: a thread allocating there waits, so its longest is shown)
            self.counters.memory_trim_max_ms = max(self.counters.memory_trim_max_ms,
                                                   round(1e3 * (time.perf_counter() - t0), 2))
            self.counters.rss_mib = round(memory.rss_mib(), 1)
            if stop.wait(self.MEMORY_EVERY_S):
                return

    def _process(self, stop: threading.Event) -> None:
        self.processor.run(stop)
        self.finished.set()

    @property
    def results(self) -> list[PartResult]:
        """The newest results (bounded), oldest first."""
        return list(self.finisher.results)

    # ---- McuEvents (called from the MCU side's threads) ----

    @property
    def running(self) -> bool:
        return self.controls.running

    def on_trigger(self, number: int, encoder: int) -> None:
        self.counts.triggers.add_trigger(number, encoder)
        self.counters.trigger_gaps = self.counts.triggers.trigger_gaps
        self.counters.triggers_inferred = self.counts.triggers.triggers_inferred
        self.counters.triggers_estimated = self.counts.triggers.triggers_estimated
        self.belt.note(time.monotonic(), encoder)
        self.processor.wake()          # a frame may be waiting for this count (processing.Processor.wake)

    def on_capture(self, number: int, count: int) -> None:
        """The MCU fired the colour head's trigger `number` at encoder `count` (its CAPTURE event)."""
        if self.colour is not None:
            self.colour.on_capture(number, count)
        self.belt.note(time.monotonic(), count)

    def on_capture_missed(self, count: int, reason: str) -> None:
        """The MCU could not fire the colour head for the part due at `count` (schedule full, or too late)."""
        if self.colour is not None:
            self.colour.on_capture_missed(count, reason)

    def on_mcu_reset(self) -> None:
        """The MCU restarted: frames from now on pair with its new life's triggers (see TriggerPairer.resync)."""
        self.counts.triggers.resync()
        if self.colour is not None:     # and the colour camera's shots with its new life's CAPTUREs
            self.colour.captures.resync()

    def on_gate(self, blocked: bool, count: int) -> None:
        self.windows.on_gate(blocked, count)

    def on_count(self, t_us: int, count: int) -> None:
        """A timestamped count (status telemetry) for free-running cameras and the belt speed."""
        self.counts.times.add_sample(t_us, count)
        self.belt.note_mcu(t_us / 1e6, count)

    def on_fault(self, text: str) -> None:
        self.faults.add(text)

    def on_fault_cleared(self, text: str) -> None:
        """A condition the MCU side raised has ended (the MCU answers again): its fault leaves the list."""
        self.faults.resolve(text)

    def healthy(self) -> bool:
        """The processing thread is alive and went round its loop within STALL_S (the heartbeat to the MCU
        depends on it: a hung daemon must stop the belt)."""
        t = self._threads.get("process")
        return t is not None and t.is_alive() and time.monotonic() - self.processor.beat < self.STALL_S

    # ---- status ----

    def status(self) -> dict:
        """The status sample's daemon fields (proto/zenoh.md). `faults` (the texts) is in every sample;
        `fault_log` (each with its count and first/last time) only when the list changed, or every
        FAULT_LOG_EVERY_S, so a repeating fault is not re-sent twice a second."""
        c = dataclasses.asdict(self.counters)
        dropped = c["dropped_capture"] + self.source.dropped
        counters = {k: (round(v, 2) if isinstance(v, float) else v) for k, v in c.items()}
        counters |= {"dropped_capture": dropped, **self.finisher.tallies(), **self.processor.tallies(),
                     **self.store.stats(), "faults_dropped": self.faults.dropped}
        if self.colour is not None:
            counters |= {**self.colour.tallies(), **self.joiner.tallies()}
        out = {"running": self.running, "belt_speed_mm_s": round(self.belt.speed_mm_s, 2),
               "encoder": self.belt.encoder, "queue": self.capture.frames.qsize(), "counters": counters,
               "faults": list(self.faults), "camera": self.source.info, "camera_warnings": list(self.source.warnings),
               "mcu": self.mcu.info() if self.mcu is not None else None}
        version, sent = self._fault_log_sent
        now = time.monotonic()
        if version != self.faults.version or now - sent >= self.FAULT_LOG_EVERY_S:
            self._fault_log_sent = (self.faults.version, now)
            out["fault_log"] = [f.as_dict() for f in self.faults.entries()]
        return out

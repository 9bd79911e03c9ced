"""The processing thread's job: give each frame its encoder count, run the pipeline, finish the windows it closes."""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from typing import Callable

from ..camera.base import Frame
from ..errors import StripelineError
from ..priority import set_thread_nice
from .finish import PartFinisher
from .faults import Faults
from .health import Counters
from .pairing import FrameCounts
from .ports import PartSink, Pipeline, Recorder
from .windows import PartWindows

log = logging.getLogger(__name__)


class Processor:
    """`run(stop)` takes frames from the capture queue until its end marker (or `stop` with the queue empty).
    `beat` is when it last went round its loop (the MCU heartbeat follows it). `publisher` and `recorder`
    are None when absent."""

    # the MCU's trigger report trails the image by a few ms over serial, more when a line error makes the
    # link ask again (retries take up to ~1.5 s): a frame waits this long for its count before it is dropped
    PAIRING_WAIT_S = 2.0
    MAX_WAITING = 256      # frames waiting for a count at most (images are large): older ones are dropped
    PROFILE_EVERY = 8      # frames per live profile published (the dashboard needs no more)
    FORGET_EVERY = 64      # frames between freeing the profiles no window needs
    # while a frame waits for its count, how often the counts are looked at without a wake (a source whose
    # counts come by another way: timestamped counts, or a report whose wake was missed)
    REPORT_POLL_S = 0.005

    def __init__(self, frames: queue.Queue, counts: FrameCounts, pipeline: Pipeline, windows: PartWindows,
                 finisher: PartFinisher, counters: Counters, faults: Faults,
                 publisher: PartSink | None = None, recorder: Recorder | None = None,
                 source_dropped: Callable[[], int] = lambda: 0, max_window_counts: int = 10**9,
                 nice: int = 0) -> None:
        self.frames = frames
        self.counts = counts
        self.pipeline = pipeline
        self.windows = windows
        self.finisher = finisher
        self.counters = counters
        self.faults = faults
        self.publisher = publisher
        self.recorder = recorder
        self.source_dropped = source_dropped     # exposures the camera itself lost (its own queue was full)
        self.max_window_counts = max_window_counts   # profiles kept for one window at most (the longest part)
        self.nice = int(nice)          # this thread's nice value (config processing.nice); applied in run()
        self._dropped_seen = 0
        self.beat = time.monotonic()
        self.unpaired_overflow = 0     # frames dropped because too many waited for their count
        self.unpaired = 0              # frames dropped because their count never came
        self.incomplete = 0            # windows the laser never got past the end of (not measured)
        self.last_encoder: int | None = None
        self._woken = threading.Event()

    def tallies(self) -> dict:
        """The processor's counters for status (beside health.Counters)."""
        return {"frames_unpaired_overflow": self.unpaired_overflow, "frames_unpaired": self.unpaired,
                "parts_incomplete": self.incomplete}

    def _apply_nice(self) -> None:
        """This thread's priority (Linux: a thread's own nice value, by its id): the part's cut is the latency's
        largest stage, and on a two-core board it shares the CPU with everything else the board runs."""
        why = set_thread_nice(self.nice)
        if why is not None:
            self.faults.add(f"processing.nice = {self.nice} not applied ({why}): the processing thread, the MCU "
                            f"link's reader and the part flusher run at the daemon's priority; run the daemon with "
                            f"CAP_SYS_NICE (systemd: LimitNICE={self.nice}) or set processing.nice = 0")

    def run(self, stop: threading.Event) -> None:
        self._apply_nice()
        # frames whose count is not known yet, oldest first; bounded by PAIRING_WAIT_S of frames
        waiting: collections.deque[tuple[Frame, float]] = collections.deque()
        while True:
            self.beat = time.monotonic()
            frame = self._next(waiting)
            if frame is None:
                self._pair(waiting, final=True)
                break
            if frame is not False:
                if len(waiting) >= self.MAX_WAITING:
                    waiting.popleft()
                    self.unpaired_overflow += 1
                    self.counters.dropped_processing += 1
                    self.faults.add("frames dropped: no encoder count came for them in time (too many waiting); "
                                    "check the MCU link and the camera trigger wiring")
                waiting.append((frame, time.monotonic()))
            self._check_drops()
            try:
                self._pair(waiting)
                self.finisher.tick()
            except Exception as exc:  # a bug on one frame or part must not stop the station silently
                if self.faults.add(f"processing error: {exc!r}"):   # the traceback once per distinct error
                    log.exception("processing failed")
                self.counters.dropped_processing += 1
            if stop.is_set() and self.frames.empty():
                break
        if not stop.is_set():
            # the source ran out (a recording's end): nothing more will come, so cut what was seen whole
            self._finish(self._whole(self.windows.close_all()), None)
            self.finisher.end()      # and the colour head's last shots joined (a station with one)
        self.finisher.flush_rejects()   # the diverter's last commands out before the MCU link closes

    def wake(self) -> None:
        """A trigger report came (the MCU link's thread): a frame waiting for its count is paired now, not at
        the next frame or the queue's timeout (that wait was a frame's spacing and more of every part's latency)."""
        self._woken.set()

    def _next(self, waiting: collections.deque):
        """The next frame from the capture queue, None (its end marker) or False (none came). While the oldest
        frame waits for its count, the wait is for its trigger report (`wake`), not for the next frame: frames
        are paired in order, so a newer one could not go first anyway."""
        if waiting:
            try:
                return self.frames.get_nowait()
            except queue.Empty:
                pass
            self._woken.wait(self.REPORT_POLL_S if self.counts.hardware_triggered else 0.05)
            self._woken.clear()
            return False
        try:
            return self.frames.get(timeout=0.05)
        except queue.Empty:
            return False

    def _whole(self, windows):
        """Windows the laser has passed the (padded) end of. One it never got past (the belt stopped with
        the part under the sheet, or the recording ended there) holds part of a part: not a measurement."""
        whole = []
        for w in windows:
            if self.last_encoder is not None and self.last_encoder >= w.end:
                whole.append(w)
                continue
            self.incomplete += 1
            self.faults.add("a part was not seen whole (the belt stopped or the source ended with it under the "
                            "laser): not measured (counter parts_incomplete)")
        return whole

    def _check_drops(self) -> None:
        """Frames lost before processing are gaps in the map: counted (dropped_capture) and raised as a fault."""
        dropped = self.counters.dropped_capture + self.source_dropped()
        if dropped > self._dropped_seen:
            self._dropped_seen = dropped
            self.faults.add("frames dropped at capture: processing is behind the camera (counter dropped_capture); "
                            "lower the frame rate or the load, or raise processing.queue_frames")

    def _pair(self, waiting: collections.deque, final: bool = False) -> None:
        while waiting:
            frame, arrived = waiting[0]
            encoder = self.counts.count_of(frame)
            if encoder is None and not final and time.monotonic() - arrived < self.PAIRING_WAIT_S:
                return
            waiting.popleft()
            if encoder is None:
                self.counters.dropped_processing += 1
                self.unpaired += 1
                self.faults.add("frames dropped: no encoder count came for them in time; check the MCU link "
                                "and the camera trigger wiring")
                continue
            self._process(frame, encoder)

    def _process(self, frame: Frame, encoder: int) -> None:
        if self.recorder is not None:
            self.recorder.write(frame.image, frame.t_us, encoder)
        try:
            profile = self.pipeline.add_frame(frame.image, encoder)
        except (StripelineError, ValueError) as exc:
            self.counters.dropped_processing += 1
            self.faults.add(f"pipeline: {exc}")
            return
        c = self.counters
        c.frames_processed += 1
        self.last_encoder = encoder if self.last_encoder is None else max(self.last_encoder, encoder)
        c.cpu_processing_s = time.thread_time()
        # the parts this profile closes first: the live views below wait, a part's result does not
        self._finish(self.windows.advance(encoder, profile), frame.received_us)
        if profile is not None and self.publisher is not None and c.frames_processed % self.PROFILE_EVERY == 0:
            self.publisher.publish_profile(encoder, self.pipeline.live(profile))   # may drop
        offer = getattr(self.publisher, "offer_frame", None)
        if profile is not None and offer is not None:
            offer(frame.image, encoder, profile)     # the live sensor view (publish.py: throttled, may drop)
        if c.frames_processed % self.FORGET_EVERY == 0:
            needed = self.windows.needed_from(encoder)
            if needed < encoder - self.max_window_counts:
                # a window longer than any part (the gate's beam blocked by debris): its profiles would pile up
                needed = encoder - self.max_window_counts
                self.faults.add("a part window is longer than processing.max_part_mm (is the entry gate's beam "
                                "blocked?): profiles before it are freed; clean the gate")
            self.pipeline.forget_before(needed)

    def _finish(self, windows, closed_t_us: int | None) -> None:
        for window in windows:
            self.finisher.finish(window, closed_t_us)
        if windows:
            self.counters.cpu_processing_s = time.thread_time()

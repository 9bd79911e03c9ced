"""Frames to encoder counts: by the MCU's trigger counter (hardware trigger) or by interpolating timestamped counts."""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from ..camera.base import Frame


class TriggerPairer:
    """Hardware-triggered cameras: frame k is the exposure of MCU trigger k, so its count is that trigger's.

    The MCU reports (trigger number, encoder count); the camera numbers its frames. The first frame fixes the
    offset between the two counters (a camera started before the MCU, or vice versa). A trigger number that
    jumps by more than one is a trigger gap (counted); a frame whose trigger never arrives is unpaired.

    After an MCU reset (`resync`) the offset is fixed again: the camera went on counting every pulse, but the
    link never heard of the last pulses the old MCU fired before it died (their reports died with it), so the
    old offset would pair every later frame with a trigger too far on. A reset MCU fires nothing until the link
    sets its trigger interval again, after the reset is told: the first frame taken after `resync` is the new
    life's first trigger. Frames before that one keep the old offset.

    Reports may come out of order (the link delivers each as it arrives, and one the line damaged when the
    link has asked for it again): each is kept by its number, whenever it comes.

    A trigger whose report was lost (line noise beyond the MCU's repair reach) is inferred from its
    neighbours: the MCU fires every `trigger_interval` counts (mcu/conveyor.c keeps a nominal schedule), so
    when the reported triggers either side of the gap are evenly spaced, and the spacing just before the gap
    agrees within a count, the lost one lies on that line (within the one count a tick may lag). Counted in
    `triggers_inferred`; a gap longer than `MAX_INFERRED_GAP` or uneven spacing (the interval changed, the
    belt stopped) leaves the frame unpaired.
    """

    MAX_INFERRED_GAP = 64
    MAX_ESTIMATE_AHEAD = 128      # triggers past the newest report before it (~3 s of the demo's frames)

    def __init__(self, keep: int = 4096) -> None:
        self._counts: collections.OrderedDict[int, int] = collections.OrderedDict()
        self._keep = keep
        self._last_trigger: int | None = None
        self._offset: int | None = None
        self._lock = threading.Lock()
        self.trigger_gaps = 0
        self.resyncs = 0
        self.triggers_inferred = 0
        self.triggers_estimated = 0
        self._recent: collections.OrderedDict[int, int] = collections.OrderedDict()   # this MCU life's newest
        # after a reset: the old life's (offset, last trigger number, time the reset was told, first frame of the
        # new life once known); frames before the new life's first keep the old offset, up to its last trigger
        self._old: list | None = None
        self._resync_trigger: int | None = None  # the new life's first trigger number, once reported

    def resync(self, t_us: int | None = None) -> None:
        """The MCU restarted (told at `t_us`, the station's monotonic clock, default now): the next frame taken
        after it is paired with the next trigger reported, whatever the camera's numbering did meanwhile."""
        with self._lock:
            now = time.monotonic_ns() // 1000 if t_us is None else int(t_us)
            self._old = [self._offset, self._last_trigger, now, None]
            self._resync_trigger = None
            self.resyncs += 1

    def add_trigger(self, number: int, encoder: int) -> None:
        with self._lock:
            if self._old is not None and self._old[3] is None and self._resync_trigger is None:
                self._resync_trigger = number
                self._last_trigger = None       # (the pulses the old life lost are no gap of the new one)
                self._recent.clear()
            if self._last_trigger is not None and number > self._last_trigger + 1:
                self.trigger_gaps += number - self._last_trigger - 1
            elif self._last_trigger is not None and number < self._last_trigger and number not in self._counts:
                # a gap's report, late (the link delivers each trigger as it comes, a repaired one after
                # newer ones): the gap it was counted in is filled
                self.trigger_gaps = max(0, self.trigger_gaps - 1)
            self._last_trigger = number if self._last_trigger is None else max(number, self._last_trigger)
            self._counts[number] = int(encoder)
            self._recent[number] = int(encoder)
            while len(self._recent) > self.MAX_ESTIMATE_AHEAD:
                self._recent.popitem(last=False)
            while len(self._counts) > self._keep:
                self._counts.popitem(last=False)

    def encoder_for(self, frame_index: int, t_us: int | None = None) -> int | None:
        """The count of the trigger that exposed this frame (taken at `t_us`), or None if that trigger has not
        been reported."""
        with self._lock:
            number, _ = self._number(frame_index, t_us)
            return None if number is None else self._count_of(number)

    def estimate_for(self, frame_index: int, t_us: int | None = None) -> int | None:
        """For a frame whose trigger report is late (damaged on the line with its neighbours, no closed gap to
        infer it across, its repair not answered yet; or the link's reader starved): its count from the newest reported trigger before it, on the MCU's nominal schedule (it fires
        every `trigger_interval` counts: the spacing of the reports before that one, which must agree within
        a count). None when that spacing is uneven, the frame is more than MAX_ESTIMATE_AHEAD triggers on, or
        its trigger is an old life's pulse whose report died with it. Counted in `triggers_estimated`."""
        with self._lock:
            number, current = self._number(frame_index, t_us)
            if number is None:
                return None
            count = self._count_of(number)
            if count is not None or not current:
                return count
            counts = self._recent                # this MCU life's own reports only
            lo = next((n for n in range(number - 1, number - self.MAX_ESTIMATE_AHEAD - 1, -1) if n in counts), None)
            if lo is None or (lo - 1) not in counts or (lo - 2) not in counts:
                return None
            step = counts[lo] - counts[lo - 1]
            if step <= 0 or abs((counts[lo - 1] - counts[lo - 2]) - step) > 1:
                return None                      # uneven: the interval changed or the belt stopped
            self.triggers_estimated += 1
            return counts[lo] + step * (number - lo)

    def _number(self, frame_index: int, t_us: int | None) -> tuple[int | None, bool]:
        """The MCU trigger number that exposed this frame (None while it is not known), and whether it is of
        the MCU's current life (not the one before a reset). Under the lock."""
        if self._old is not None:
            old_offset, old_last, told_us, first_new = self._old
            if first_new is None and t_us is not None and t_us >= told_us:
                if self._resync_trigger is None:
                    return None, True       # the new life has not reported its first pulse yet
                self._old[3] = first_new = frame_index
                self._offset = self._resync_trigger - frame_index
            before = frame_index < first_new if first_new is not None else t_us is not None and t_us < told_us
            if before:
                if old_offset is None or old_last is None or frame_index + old_offset > old_last:
                    return None, False      # an old-life pulse whose report died with it
                return frame_index + old_offset, False
        if self._offset is None:
            if not self._counts:
                return None, True
            # the source and the MCU share the trigger numbering unless told otherwise; if the frame's
            # number is not among the reported triggers, align it to the oldest trigger we know
            self._offset = 0 if frame_index in self._counts else next(iter(self._counts)) - frame_index
        return frame_index + self._offset, True

    def _count_of(self, number: int) -> int | None:
        """The reported count of trigger `number`, or one inferred across a lost report (see the class)."""
        count = self._counts.get(number)
        if count is not None:
            return count
        counts = self._counts
        lo = next((n for n in range(number - 1, number - self.MAX_INFERRED_GAP, -1) if n in counts), None)
        if lo is None:
            return None
        hi = next((n for n in range(number + 1, lo + self.MAX_INFERRED_GAP + 1) if n in counts), None)
        if hi is None or (lo - 1) not in counts:
            return None                          # the gap is not closed yet (or too long): wait, or stay unpaired
        step = counts[lo] - counts[lo - 1]
        span = counts[hi] - counts[lo]
        if step <= 0 or abs(span - step * (hi - lo)) > 1:
            return None                          # uneven: the interval changed or the belt stopped in the gap
        self.triggers_inferred += 1
        return counts[lo] + round(span * (number - lo) / (hi - lo))


class CountInterpolator:
    """Free-running cameras: the MCU's timestamped counts (status telemetry, gate events) give count(t);
    a frame's count is interpolated at its timestamp. Extrapolates at most `max_extrapolate_us` past the
    newest sample (beyond that the frame waits: the belt may have stopped or changed speed)."""

    def __init__(self, keep: int = 2048, max_extrapolate_us: int = 50_000) -> None:
        self._t = collections.deque(maxlen=keep)
        self._c = collections.deque(maxlen=keep)
        self._lock = threading.Lock()
        self.max_extrapolate_us = max_extrapolate_us

    def add_sample(self, t_us: int, count: int) -> None:
        with self._lock:
            if self._t and t_us <= self._t[-1]:
                return  # a late or duplicate sample adds nothing and would break monotonic interpolation
            self._t.append(int(t_us))
            self._c.append(int(count))

    def count_at(self, t_us) -> np.ndarray | int | None:
        with self._lock:
            if len(self._t) < 2:
                return None
            t = np.fromiter(self._t, np.int64, len(self._t))
            c = np.fromiter(self._c, np.int64, len(self._c))
        query = np.asarray(t_us, dtype=np.int64)
        if np.any(query > t[-1] + self.max_extrapolate_us) or np.any(query < t[0]):
            return None
        # linear extrapolation past the newest sample uses the last segment's speed
        rate = (c[-1] - c[-2]) / max(t[-1] - t[-2], 1)
        value = np.where(query <= t[-1], np.interp(query, t, c), c[-1] + rate * (query - t[-1]))
        out = np.rint(value).astype(np.int64)
        return int(out) if out.ndim == 0 else out


class FrameCounts:
    """A frame's encoder count, whichever way it is known: its own (a recording), its MCU trigger's (a
    hardware-triggered camera) or interpolated at its timestamp (a free-running one); None while unknown."""

    # a frame whose trigger report has not come this long after it was taken (damaged, its repair taking up to
    # ~1.5 s, and no later report yet to infer it from) gets the count the MCU's schedule gives it (TriggerPairer.estimate_for)
    # rather than be dropped at processing's PAIRING_WAIT_S (2 s)
    ESTIMATE_AFTER_US = 1_200_000

    def __init__(self, hardware_triggered: bool) -> None:
        self.hardware_triggered = hardware_triggered
        self.triggers = TriggerPairer()
        self.times = CountInterpolator()

    def count_of(self, frame: Frame) -> int | None:
        if frame.encoder is not None:
            return frame.encoder
        if self.hardware_triggered:
            count = self.triggers.encoder_for(frame.index, frame.t_us)
            if count is None and frame.received_us and (
                    time.monotonic_ns() // 1000 - frame.received_us >= self.ESTIMATE_AFTER_US):
                count = self.triggers.estimate_for(frame.index, frame.t_us)
            return count
        value = self.times.count_at(frame.t_us)
        return None if value is None else int(value)

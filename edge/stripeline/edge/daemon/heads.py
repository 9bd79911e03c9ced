"""Joining a part's two results (laser head, colour head) into one record, each part within a bound of time."""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from typing import Callable

from ..parts.recipe import HeadSettings, MEASUREMENTS
from .colour_head import ColourShot

HEAD_KEYS = MEASUREMENTS + ("class", "decision")


@dataclass
class LaserPart:
    """A part the laser head finished, waiting for its colour shot. `expected` is the count at which the colour
    head should have fired for it (its centre count plus the laser -> colour head distance)."""

    record: dict
    expected: int
    payload: object = None                  # what the finisher needs back (window, patch, meta, times)
    added: float = field(default_factory=time.monotonic)
    passed: float | None = None             # when the belt was first seen past the colour head for it


@dataclass
class Joined:
    record: dict                            # the part record with both heads' fields
    laser: LaserPart | None
    shot: ColourShot | None


def head_result(record: dict) -> dict:
    return {k: record[k] for k in HEAD_KEYS if k in record}


def join_record(laser: dict | None, shot: ColourShot | None, settings: HeadSettings,
                missing_reason: str | None = None, *, laser_to_head: int = 0) -> dict:
    """The published record of one part: `laser` (the laser head's record, None: it saw no part) and `shot`
    (None, or a shot with no measurements: the colour head saw nothing) -> heads, class_head, agreement and
    disagree (both measured) or missing_head and missing_reason (one did). proto/zenoh.md `part`."""
    colour = shot.measurements if shot is not None else None
    if laser is None and colour is None:
        raise ValueError("a part needs at least one head's measurements")
    heads = {}
    if laser is not None:
        heads["laser"] = head_result(laser)
    if colour is not None:
        heads["colour"] = {**head_result(colour), "capture_count": int(shot.capture_count),
                           "points": int(shot.points), "process_ms": round(float(shot.process_ms), 1)}
    if laser is None:
        # seen by the colour head only: its own record, placed where the laser would have seen it
        record = dict(colour)
        record["centre_count"] = int(shot.capture_count) - laser_to_head
        record.update(heads=heads, class_head=settings.class_head, missing_head="laser",
                      missing_reason=missing_reason or "the laser head saw no part at this count")
        return record
    if "max_height_mm" not in laser:
        # a part the laser head saw but could not measure (finish.unmeasured: its verdict stands, it was
        # diverted): the colour head's measurements, when it had them, go with it
        record = dict(laser)
        record["class_head"] = settings.class_head
        heads.pop("laser")
        if colour is not None:
            record.update(heads=heads, missing_head="laser",
                          missing_reason=str(laser.get("not_measured", "the laser head could not measure it")))
        return record
    record = dict(laser)
    record["heads"] = heads
    record["class_head"] = settings.class_head
    if colour is None:
        record["missing_head"] = "colour"
        record["missing_reason"] = (shot.reason if shot is not None and shot.reason else missing_reason) \
            or "the colour head gave no result for this part"
        return record
    # each figure both heads measured (a pipeline may measure fewer than the six)
    agreement = {k: round(colour[k] - laser[k], 3) for k in ("max_height_mm", "top_range_mm") if k in colour and k in laser}
    if laser.get("volume_mm3", 0) > 0 and "volume_mm3" in colour:
        agreement["volume_pct"] = round(100.0 * (colour["volume_mm3"] - laser["volume_mm3"]) / laser["volume_mm3"], 2)
    disagree = (abs(agreement.get("max_height_mm", 0.0)) > settings.max_height_tol_mm
                or abs(agreement.get("top_range_mm", 0.0)) > settings.top_range_tol_mm
                or abs(agreement.get("volume_pct", 0.0)) > settings.volume_tol_pct)
    if settings.class_head == "colour":
        # the colour head names the part: its measurements and verdict are the part's
        for k in ("failed_limits", "probability", "model_id", *HEAD_KEYS):
            if k in colour:
                record[k] = colour[k]
    elif settings.class_head == "both":
        classes_differ = colour["class"] != laser["class"]
        disagree = disagree or classes_differ
        if classes_differ or colour["decision"] != "pass" or laser["decision"] != "pass":
            record["decision"] = "fail"
    record["agreement"] = agreement
    record["disagree"] = bool(disagree)
    return record


class HeadJoiner:
    """Pairs laser parts with colour shots in belt order. Both heads see the parts in the order the belt
    carries them, so the oldest laser part and the oldest shot either belong together (their counts within
    `match_counts`) or the older of the two has no partner: a shot well before the laser part is a part the
    laser did not see; a laser part well before the shot lost its shot (dropped, or its CAPTURE lost).

    Nothing waits without bound: a laser part with no shot yet is published with the colour head missing
    `wait_s` after the belt passed the colour head for it (processing time), or `max_wait_s` after it was
    finished whatever the belt did (a stopped belt); a shot nobody claims goes out as a colour-only part once
    the laser has gone `settle_counts` past it, or after `max_wait_s`. Untimed (`timed` False: a recording
    read flat out) only the counts decide, and the end of the colour head's source. `progress()` -> (belt count, laser's
    newest count, colour head's newest capture count, colour head finished) (None when not known)."""

    def __init__(self, settings: Callable[[], HeadSettings], laser_to_head: int, *, match_counts: int,
                 settle_counts: int, progress: Callable[[], tuple], wait_s: float = 2.0, max_wait_s: float = 30.0,
                 keep: int = 256, timed: bool = True) -> None:
        self.settings = settings
        # a recording read flat out has no belt time: parts then wait on the heads' progress in counts only
        self.timed = timed
        self.laser_to_head = int(laser_to_head)
        self.match_counts = int(match_counts)
        self.settle_counts = int(settle_counts)
        self.progress = progress
        self.wait_s = wait_s
        self.max_wait_s = max_wait_s
        self.keep = keep
        self.laser: collections.deque[LaserPart] = collections.deque()
        self.shots: collections.deque[ColourShot] = collections.deque()
        self.joined = 0            # parts both heads measured
        self.colour_missing = 0    # laser parts published without a colour measurement
        self.laser_missing = 0     # colour-only parts
        self.empty_shots = 0       # shots of nothing no laser part claimed (neither head measured anything)
        self.overflow = 0          # waiting items pushed out by the bound (published as missing at once)
        self.disagreements = 0
        self.unmeasured = 0        # laser parts not measured (finish.unmeasured) that went through the join
        self.last_wait_s = 0.0
        self.max_wait_seen_s = 0.0
        self.late = 0              # shots that came after their part had gone out without them (dropped)
        # where the parts that went out without their shot expected it: a shot that comes later is theirs
        self._gone: collections.deque[int] = collections.deque(maxlen=64)

    def add_laser(self, record: dict, payload=None) -> LaserPart:
        part = LaserPart(record, int(record["centre_count"]) + self.laser_to_head, payload)
        self.laser.append(part)
        return part

    def add_shots(self, shots) -> None:
        for shot in shots:
            self.shots.append(shot)

    def tallies(self) -> dict:
        done = self.joined + self.colour_missing
        return {"colour_parts": self.joined, "colour_missing": self.colour_missing,
                "colour_only": self.laser_missing, "colour_empty_shots": self.empty_shots,
                "colour_join_overflow": self.overflow, "colour_disagree": self.disagreements,
                "colour_hit_rate": round(self.joined / done, 4) if done else 0.0,
                "colour_waiting": len(self.laser), "colour_late": self.late,
                "colour_wait_last_ms": round(1000 * self.last_wait_s, 1),
                "colour_wait_max_ms": round(1000 * self.max_wait_seen_s, 1)}

    def ready(self, now: float | None = None, final: bool = False, progress: tuple | None = None) -> list[Joined]:
        """Every part whose join is decided, in belt order; `final`: the session ended, decide them all.
        `progress`: a snapshot of progress() taken before the newest shots were added."""
        now = time.monotonic() if now is None else now
        belt, laser_at, colour_at, colour_done = self.progress() if progress is None else progress
        out: list[Joined] = []
        m = self.match_counts
        while self.laser and self.shots:
            part, shot = self.laser[0], self.shots[0]
            if abs(shot.capture_count - part.expected) <= m:
                out.append(self._emit(self.laser.popleft(), self.shots.popleft()))
            elif shot.capture_count < part.expected:
                self._shot_alone(self.shots.popleft(), out, "the laser head saw no part at this count")
            else:
                out.append(self._emit(self.laser.popleft(), None,
                                      f"no colour shot near count {part.expected} (the next came at "
                                      f"{shot.capture_count}): its CAPTURE or its frame was lost"))
        while self.laser:
            part = self.laser[0]
            reason = None
            if final:
                reason = "the session ended before the colour head's result came"
            elif colour_done:
                reason = "the colour head stopped (its camera or recording ended, or the station is stopping)"
            elif len(self.laser) > self.keep:
                self.overflow += 1
                reason = f"more than {self.keep} parts waited for the colour head"
            elif colour_at is not None and colour_at > part.expected + m:
                reason = (f"no colour shot near count {part.expected}: the colour head has gone past it "
                          f"(shot dropped or its CAPTURE lost)")
            else:
                here = max((c for c in (belt, colour_at) if c is not None), default=None)
                if part.passed is None and here is not None and here > part.expected + m:
                    part.passed = now
                if not self.timed:
                    pass
                elif part.passed is not None and now - part.passed >= self.wait_s:
                    reason = (f"no colour result within {self.wait_s:g} s of the part passing the colour head "
                              f"(processing behind, or the shot was lost)")
                elif now - part.added >= self.max_wait_s:
                    reason = (f"the part did not reach the colour head within {self.max_wait_s:g} s "
                              f"(belt stopped?)")
            if reason is None:
                break
            out.append(self._emit(self.laser.popleft(), None, reason))
        while self.shots:
            shot = self.shots[0]
            if self._late(shot):
                self.shots.popleft()
                continue
            settled = laser_at is not None and laser_at >= shot.capture_count - self.laser_to_head + self.settle_counts
            stale = self.timed and now - shot.arrived >= self.max_wait_s
            if not (final or settled or len(self.shots) > self.keep or stale):
                break
            self._shot_alone(self.shots.popleft(), out, "the laser head saw no part at this count")
        return out

    def _late(self, shot: ColourShot) -> bool:
        """The shot's part went out already (colour missing): it is no part of its own (counted late)."""
        if any(abs(shot.capture_count - e) <= self.match_counts for e in self._gone):
            self.late += 1
            return True
        return False

    def _shot_alone(self, shot: ColourShot, out: list, reason: str) -> None:
        if self._late(shot):
            return
        if shot.measurements is None:
            self.empty_shots += 1          # the gate saw something neither head measured
            return
        self.laser_missing += 1
        out.append(Joined(join_record(None, shot, self.settings(), reason, laser_to_head=self.laser_to_head),
                          None, shot))

    def _emit(self, part: LaserPart, shot: ColourShot | None, reason: str | None = None) -> Joined:
        # how long the laser's part waited for its shot (the belt's travel to the head, then the processing)
        self.last_wait_s = time.monotonic() - part.added
        self.max_wait_seen_s = max(self.max_wait_seen_s, self.last_wait_s)
        record = join_record(part.record, shot, self.settings(), reason, laser_to_head=self.laser_to_head)
        if shot is None:
            self._gone.append(part.expected)
        if "max_height_mm" not in part.record:
            self.unmeasured += 1           # the laser could not measure it (its own counter); not a hit or a miss
        elif "missing_head" in record:
            self.colour_missing += 1
        else:
            self.joined += 1
            self.disagreements += record["disagree"]
        return Joined(record, part, shot)

"""The edge daemon's collaborators as typed protocols: camera, pipeline, store, publisher, MCU, recorder.

Each is passed to EdgeDaemon at construction; the daemon never probes them for optional methods. The
optional ones (publisher, MCU, recorder) are None when absent: a replay has no MCU, a test no publisher.
"""

from __future__ import annotations

import threading
from typing import Any, Iterator, Protocol, runtime_checkable

import numpy as np

from ..camera.base import Frame
from ..store import StoredPart
from .health import Counters

# What Pipeline.add_frame returns for one frame: opaque to the daemon, which only hands it back to the
# pipeline (live, part_spans, clear_of); stripeline.edge.laser.scan.Profile for the laser pipeline.
Profile = Any


@runtime_checkable
class Camera(Protocol):
    """Frames in (stripeline.edge.camera: device, recording, renderer; their base CameraSource has the defaults)."""

    hardware_triggered: bool    # frame k is the exposure of MCU trigger k (else paired by its timestamp)
    live: bool                  # frames come at the world's pace (else, a recording flat out, they can wait)
    info: dict                  # what the source is and what it really applied (for status)
    warnings: list[str]         # settings the driver ignored (for status)
    dropped: int                # exposures the source itself lost (its own queue was full)

    @property
    def backlog(self) -> int:
        """Exposures taken but not yet handed over."""

    def frames(self, stop: threading.Event) -> Iterator[Frame]:
        """Frames until the source is exhausted or `stop` is set; a CameraError when the camera fails."""

    def close(self) -> None: ...


@runtime_checkable
class Pipeline(Protocol):
    """Frames to profiles to measured parts (stripeline.edge.daemon.pipeline.LaserPipeline)."""

    min_padding_counts: int     # window padding that keeps a whole part and its patch border in the cut
    ready_delay_counts: int     # counts after a window's end when nothing on it can be lit any more
    tops_lit_later: bool        # the sheet lights tops after their feet: only ready_delay_counts is safe

    def add_frame(self, image: np.ndarray, encoder: int) -> Profile | None: ...

    def live(self, profile: Profile) -> np.ndarray:
        """The profile's heights (mm, NaN unseen) for the live view."""

    def part_spans(self, profile: Profile, gap_counts: int) -> list[tuple[int, int]]:
        """Count ranges where this profile sees something above the threshold (virtual gates)."""

    def clear_of(self, profile: Profile, start: int, end: int) -> bool:
        """True when this profile sees nothing on the belt stretch [start, end] (counts)."""

    def cut(self, start: int, end: int) -> list[tuple[dict, np.ndarray, dict]]:
        """Every part seen between the counts: [(measurements, height patch, patch meta)]."""

    def forget_before(self, count: int) -> int:
        """Free what no window before `count` needs any more; returns how much was freed."""

    def reload(self, recipe_path) -> None:
        """Swap the recipe (called from a command thread)."""

    def head_settings(self) -> Any:
        """The recipe's [heads] settings now (parts.recipe.HeadSettings; read by a station with a colour head)."""


@runtime_checkable
class Store(Protocol):
    """The durable part log (stripeline.edge.store.PartStore): a part is stored before it is published."""

    problem: str | None         # why the newest part could not be written (None: it was)

    def add(self, measurements: dict, heightmap: np.ndarray | None = None,
            hm_meta: dict | None = None) -> StoredPart:
        """Store a part; one the disk refuses comes back with durable False (held, published anyway)."""

    def retry_held(self) -> int:
        """Write held parts while the disk takes them; returns how many are still held."""

    def prune(self, now: float | None = None, max_rows: int | None = None) -> int:
        """Apply retention (at most `max_rows` deletions); returns how many parts were deleted."""

    def stats(self) -> dict:
        """Counts for status: store_bytes, parts_held, store_failures, parts_lost, parts_pruned."""


@runtime_checkable
class PartSink(Protocol):
    """Where results go out (stripeline.edge.publish.PartPublisher)."""

    def notify(self) -> None:
        """A part was stored: send it as soon as someone listens."""

    def publish_profile(self, encoder: int, profile: np.ndarray) -> None:
        """A live profile (heights in mm); may be dropped."""

    def publish_colour(self, record: dict, shot) -> None:
        """The colour head's height map and cloud of the stored part `record` (daemon.colour_head.ColourShot)."""


@runtime_checkable
class McuEvents(Protocol):
    """What the MCU side calls on the daemon (from its own threads)."""

    running: bool               # the belt was asked to run (start-up or cmd/start)
    counters: Counters          # the MCU side sets serial_errors

    def on_trigger(self, number: int, encoder: int) -> None: ...

    def on_gate(self, blocked: bool, count: int) -> None:
        """An entry-gate edge: opens (blocked) or closes a part window."""

    def on_capture(self, number: int, count: int) -> None:
        """The MCU fired the colour head (its `number`-th CAPTURE) at encoder `count`."""

    def on_capture_missed(self, count: int, reason: str) -> None:
        """The MCU could not fire the colour head for the part due at `count`."""

    def on_count(self, t_us: int, count: int) -> None:
        """A count at a time on the station's monotonic clock (MCU status telemetry)."""

    def on_fault(self, text: str) -> None: ...

    def on_fault_cleared(self, text: str) -> None:
        """A fault raised with this text has ended (the MCU answers again)."""

    def healthy(self) -> bool:
        """The processing thread is turning: the heartbeat to the MCU may be sent."""


@runtime_checkable
class Mcu(Protocol):
    """The conveyor MCU (stripeline.edge.daemon.link_adapter.McuAdapter); events go to what is attached."""

    def attach(self, events: McuEvents) -> None: ...

    def detach(self) -> None: ...

    def schedule_reject(self, count: int) -> None:
        """Fire the diverter at `count`; a refusal is reported to the attached events as a fault."""

    def motor(self, on: bool) -> None: ...

    def info(self) -> dict:
        """The MCU's state for status."""


@runtime_checkable
class Recorder(Protocol):
    """Saves each processed frame with its count (stripeline.edge.recording.RecordingWriter)."""

    def write(self, image: np.ndarray, t_us: int, encoder: int) -> int: ...

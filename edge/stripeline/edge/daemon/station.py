"""One station assembled from its config: calibration, pipeline, camera, MCU, store, Zenoh; closed in order."""

from __future__ import annotations

import json
import logging
import math
import sys

from stripeline.proto.session import ZenohError, close_session, open_session_within

from ..calibration import Calibration
from ..errors import CalibrationError
from ..publish import PartPublisher, StationServer
from ..store import PartStore
from . import memory
from .alarms import StationAlarms
from .config import ConfigError, StationConfig
from .core import EdgeDaemon
from .finish import OnPart
from .ports import Camera

log = logging.getLogger(__name__)


class Station:
    """`with Station(config) as st:` runs the daemon; leaving the block stops it and closes everything,
    even when start-up fails half way. `source` may be given (the demo passes its renderer); otherwise it
    is built from the config. The MCU link is opened from `mcu.url`, except for a recording (no MCU).

    Built in dependency order, each part complete when made: the part publisher, then the daemon that
    hands it parts, then the server whose status and commands are the daemon's."""

    # glibc's arenas, set as the station is made (before its threads, which would each take one of up to
    # 8 per core): with 16, their heaps grew ~14 MiB/h through a 20-minute life (fragmentation: the bytes in
    # use flat), with 2 the RSS was flat after its warm-up (docs/station.md "Memory"). MALLOC_ARENA_MAX in the
    # environment wins.
    MALLOC_ARENA_MAX = 2

    def __init__(self, config: StationConfig, source: Camera | None = None, record_to=None,
                 on_part: OnPart | None = None, colour_source: Camera | None = None,
                 open_timeout_s: float | None = None) -> None:
        self.config = config
        self.open_timeout_s = open_timeout_s   # how long a client waits for its Zenoh router (None: for ever)
        self.source = source
        self.colour_source = colour_source     # the colour head's camera ([colour]; the demo passes its renderer)
        self.colour = None
        self.mcu = None
        self.record_to = record_to
        self.on_part = on_part
        self._closers: list = []
        self.malloc = memory.tune(arena_max=self.MALLOC_ARENA_MAX)

    def __enter__(self) -> "Station":
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _open_session(self, cfg):
        """A peer opens at once; a client only once its router answers: say so within 5 s, and give up after
        open_timeout_s (the run's --duration) with a clear error rather than hang silently."""
        def slow():
            print(f"edge {cfg.station}: no Zenoh router answers at {', '.join(cfg.connect) or '(no endpoint)'} yet "
                  f"({cfg.zenoh_mode} mode); still trying (start one with `stripeline router`, or run in peer mode)",
                  file=sys.stderr, flush=True)

        session = open_session_within(self.open_timeout_s, cfg.zenoh_mode, cfg.connect, cfg.listen, slow_after=4.0,
                                      on_slow=slow, **cfg.zenoh_options)
        if session is None:
            raise ZenohError(f"no Zenoh router answered at {', '.join(cfg.connect) or '(no endpoint)'} within "
                             f"{self.open_timeout_s:g} s ({cfg.zenoh_mode} mode): start the router, check the "
                             f"endpoint, or run the edge in peer mode (-m peer)")
        return session

    def _open(self) -> None:
        from ..camera import open_source
        from .pipeline import LaserPipeline

        cfg = self.config
        replay = cfg.camera.get("source") == "recording"
        if cfg.calibration is None:
            raise CalibrationError(f"{cfg.source or 'station config'}: 'calibration' is missing; the station "
                                   f"refuses to measure without one (run 'stripeline calibrate')")
        if not replay and not cfg.mcu_url:
            raise ConfigError(f"{cfg.source or 'station config'}: 'mcu.url' is missing: a live station needs "
                              f"its conveyor MCU (e.g. /dev/ttyUSB0; `stripeline devices` lists candidates)")
        if not cfg.calibration.is_file():    # (the loader's own hint names replay's --calib: not this command's)
            raise CalibrationError(f"{cfg.source or 'station config'}: 'calibration' names {cfg.calibration}, which "
                                   f"is not a file; make it with `stripeline calibrate camera ... --out "
                                   f"{cfg.calibration}` and the later steps (docs/calibration.md), or fix the path")
        self.calibration = Calibration.load(cfg.calibration)
        self.calibration_dict = json.loads(cfg.calibration.read_text())
        self.pipeline = LaserPipeline(self.calibration, cfg.recipe, cfg.height_threshold_mm)
        if self.source is None:
            self.source = open_source(cfg.camera)
        self._closers.append(self.source.close)
        if cfg.colour is not None:
            self._open_colour_measurer()
        if not replay:
            from .link_adapter import McuAdapter
            self.mcu = McuAdapter.open(cfg.mcu_url, cfg)
            self._closers.append(self.mcu.close)
        self.store = PartStore(cfg.store, cfg.station, limits=cfg.store_limits)
        self._closers.append(self.store.close)
        self.session = self._open_session(cfg)
        self._closers.append(lambda: close_session(self.session))
        recorder = None
        if self.record_to is not None:
            from ..recording import RecordingWriter
            recorder = RecordingWriter(self.record_to, self.calibration_dict,
                                       {"source": self.source.info, "station": cfg.station})
            self._closers.append(recorder.close)
        self.publisher = PartPublisher(self.session, cfg.station, self.store, key=cfg.key, nice=cfg.processing_nice)
        self._closers.append(self.publisher.close)
        self.publisher.start()
        if cfg.colour is not None:
            self._open_colour(recorder)
        self.daemon = EdgeDaemon(cfg, self.source, self.pipeline, self.store, self.publisher, self.mcu,
                                 self.calibration.mm_per_count, recorder, self.on_part, colour=self.colour)
        # the health rules judge each status sample; their changes go out on `alarm` once the server is up
        self.alarms = StationAlarms(cfg.alarms, publish=lambda change: self.server.publish_alarm(change))
        self.server = StationServer(
            self.session, cfg.station, self.publisher, token=cfg.token, config=self._public_config,
            calibration=lambda: self.calibration_dict, status=lambda: self.alarms.watch(self.daemon.status()),
            commands=self.daemon.controls.commands(), recipe_dir=cfg.recipe.parent if cfg.recipe else None)
        self._closers.append(self.server.close)
        self.server.start()
        self.daemon.start()
        self._closers.append(self.daemon.stop)

    def _public_config(self) -> dict:
        """The `config` reply: the station config and the recipe's limits now (the dashboard draws them)."""
        limits = self.pipeline.recipe.limits
        return {**self.config.public(), "limits": {
            k: [b.minimum if math.isfinite(b.minimum) else None, b.maximum if math.isfinite(b.maximum) else None]
            for k, b in limits.items()}}

    def _open_colour_measurer(self) -> None:
        """The colour head's reconstruction from the calibration's rig; the distance the MCU fires it at (entry
        gate -> head) follows from the rig's calibrated offset unless [colour] gate_to_head says otherwise."""
        from .colour_measure import ColourMeasurer

        cfg = self.config
        self.colour_measurer = ColourMeasurer.for_station(self.calibration, self.pipeline,
                                                          pattern=cfg.colour.get("pattern"),
                                                          where=str(cfg.source or "station config"))
        if not cfg.colour.get("gate_to_head"):
            cfg.colour["gate_to_head"] = cfg.gate_to_laser + self.colour_measurer.offset_counts

    def _open_colour(self, recorder) -> None:
        from ..camera import open_colour_source
        from .colour_head import ColourHead

        cfg = self.config
        if self.colour_source is None:
            self.colour_source = open_colour_source(cfg.colour)
        self._closers.append(self.colour_source.close)
        self.colour = ColourHead(self.colour_source, self.colour_measurer, queue_shots=cfg.colour["queue_shots"],
                                 record=recorder.write_colour if recorder is not None else None)

    def close(self) -> None:
        # reverse order: daemon first (no new parts), then server, publisher, recorder, session, store, MCU, camera
        while self._closers:
            closer = self._closers.pop()
            try:
                closer()
            except Exception:  # keep closing the rest; a half-closed station must not leak s51 or sockets
                log.exception("closing %s failed", closer)

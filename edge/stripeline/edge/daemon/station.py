"""One station assembled from its config: calibration, pipeline, camera, MCU, store, Zenoh; closed in order."""

from __future__ import annotations

import json
import logging

from ..calibration import Calibration
from stripeline.proto.session import close_session, open_session

from ..publish import StationPublisher
from ..store import PartStore
from .core import EdgeDaemon

log = logging.getLogger(__name__)


class Station:
    """`with Station(config) as st:` runs the daemon; leaving the block stops it and closes everything,
    even when start-up fails half way. `source` and `mcu` may be given (the demo passes the renderer and
    the emulated MCU's link); otherwise they are built from the config."""

    def __init__(self, config, source=None, mcu=None, record_to=None, on_part=None) -> None:
        self.config = config
        self.source = source
        self.mcu = mcu
        self.record_to = record_to
        self.on_part = on_part
        self._closers: list = []

    def __enter__(self) -> "Station":
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _open(self) -> None:
        from ..camera import open_source
        from .pipeline import LaserPipeline

        cfg = self.config
        if cfg.calibration is None:
            from ..errors import CalibrationError
            raise CalibrationError(f"{cfg.source or 'station config'}: 'calibration' is missing; the station "
                                   f"refuses to measure without one (run 'stripeline calibrate')")
        if self.mcu is None and cfg.camera.get("source") != "recording" and not cfg.mcu_url:
            from .config import ConfigError
            raise ConfigError(f"{cfg.source or 'station config'}: 'mcu.url' is missing: a live station needs "
                              f"its conveyor MCU (e.g. /dev/ttyUSB0; `stripeline devices` lists candidates)")
        self.calibration = Calibration.load(cfg.calibration)
        self.calibration_dict = json.loads(cfg.calibration.read_text())
        self.pipeline = LaserPipeline(self.calibration, cfg.recipe, cfg.height_threshold_mm)
        if self.source is None:
            self.source = open_source(cfg.camera)
        self._closers.append(self.source.close)
        if self.mcu is None and cfg.camera.get("source") != "recording":
            from .link_adapter import McuAdapter
            self.mcu = McuAdapter.open(cfg.mcu_url, cfg)
        if self.mcu is not None:
            self._closers.append(self.mcu.close)
        self.store = PartStore(cfg.store, cfg.station)
        self._closers.append(self.store.close)
        self.session = open_session(cfg.zenoh_mode, cfg.connect, cfg.listen)
        self._closers.append(lambda: close_session(self.session))
        recorder = None
        if self.record_to is not None:
            from ..recording import RecordingWriter
            recorder = RecordingWriter(self.record_to, self.calibration_dict,
                                       {"source": self.source.info, "station": cfg.station})
            self._closers.append(recorder.close)
        # the publisher answers status and commands from the daemon made next (split in the next commit)
        self.publisher = StationPublisher(
            self.session, cfg.station, self.store, token=cfg.token, config=cfg.public,
            calibration=lambda: self.calibration_dict, status=lambda: self.daemon.status(),
            commands={name: (lambda request, name=name: self.daemon.controls.commands()[name](request))
                      for name in ("start", "stop", "recipe")})
        self.daemon = EdgeDaemon(cfg, self.source, self.pipeline, self.store, self.publisher, self.mcu,
                                 self.calibration.mm_per_count, recorder, self.on_part)
        self.publisher.start()
        self._closers.append(self.publisher.close)
        self.daemon.start()
        self._closers.append(self.daemon.stop)

    def close(self) -> None:
        # reverse order: daemon first (no new parts), then publisher, MCU, store, session
        while self._closers:
            closer = self._closers.pop()
            try:
                closer()
            except Exception:  # keep closing the rest; a half-closed station must not leak s51 or sockets
                log.exception("closing %s failed", closer)

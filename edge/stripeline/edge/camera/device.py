"""An OpenCV camera (V4L2 index or device path) with exposure and gain set, read back and checked."""

from __future__ import annotations

import logging
import threading
import time

import cv2
import numpy as np

from ..recording import to_laser_image
from .base import CameraError, CameraSource, Frame

log = logging.getLogger(__name__)


class DeviceSource(CameraSource):
    def __init__(self, device, exposure: float | None = None, gain: float | None = None,
                 width: int | None = None, height: int | None = None, fps: float | None = None,
                 laser_channel: str = "red", hardware_triggered: bool = False, colour: bool = False) -> None:
        self.colour = colour        # the colour head's camera: whole RGB frames, not the laser's channel
        self.device = int(device) if str(device).isdigit() else str(device)
        self.cap = cv2.VideoCapture(self.device, cv2.CAP_V4L2)
        if not self.cap.isOpened():
            raise CameraError(f"camera {device!r} cannot be opened: check it is plugged in, that "
                              f"`stripeline devices` lists it, and that you are in the 'video' group")
        self.laser_channel = laser_channel
        self.hardware_triggered = hardware_triggered
        self.warnings: list[str] = []
        wanted = {}
        if width:
            wanted[cv2.CAP_PROP_FRAME_WIDTH] = ("width", float(width))
        if height:
            wanted[cv2.CAP_PROP_FRAME_HEIGHT] = ("height", float(height))
        if fps:
            wanted[cv2.CAP_PROP_FPS] = ("fps", float(fps))
        if exposure is not None:
            # V4L2 wants auto exposure off (1 = manual in the V4L2 menu) before a manual value sticks
            self.cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)
            wanted[cv2.CAP_PROP_EXPOSURE] = ("exposure", float(exposure))
        if gain is not None:
            wanted[cv2.CAP_PROP_GAIN] = ("gain", float(gain))
        applied = {}
        for prop, (name, value) in wanted.items():
            accepted = self.cap.set(prop, value)
            got = self.cap.get(prop)
            applied[name] = got
            if not accepted or abs(got - value) > max(1e-3, 0.01 * abs(value)):
                # the classic silent failure of Linux camera controls: say it plainly
                msg = (f"camera {device!r}: the driver ignored {name}={value:g} (reads back {got:g}); "
                       f"check `v4l2-ctl -d {device} --list-ctrls` for its range, or set it in the camera's own tool")
                self.warnings.append(msg)
                log.warning(msg)
        self.info = {"source": "device", "device": str(device), "applied": applied,
                     "backend": self.cap.getBackendName(), "hardware_triggered": hardware_triggered}

    @classmethod
    def from_config(cls, camera: dict, colour: bool = False) -> "DeviceSource":
        return cls(camera.get("device", 0), camera.get("exposure"), camera.get("gain"), camera.get("width"),
                   camera.get("height"), camera.get("fps"), camera.get("laser_channel", "red"),
                   bool(camera.get("hardware_triggered", False)), colour=colour)

    def frames(self, stop: threading.Event):
        index = 0
        failures = 0
        while not stop.is_set():
            ok, image = self.cap.read()
            t_us = time.monotonic_ns() // 1000
            if not ok:
                failures += 1
                if failures > 50:
                    raise CameraError(f"camera {self.device!r} stopped delivering frames (unplugged, or trigger never comes?)")
                time.sleep(0.01)
                continue
            failures = 0
            if self.colour:
                if image.ndim != 3 or image.shape[2] < 3:
                    raise CameraError(f"camera {self.device!r} gives {image.shape} frames: the colour head needs a "
                                      f"colour camera (3 channels)")
                image = np.ascontiguousarray(image[:, :, 2::-1])        # OpenCV's BGR -> RGB
            else:
                image = to_laser_image(image, self.laser_channel)
            yield Frame(image, t_us, index)
            index += 1

    def close(self) -> None:
        self.cap.release()

"""The live sensor view: the latest camera frame, downscaled and throttled, with its extracted stripe and profile, on `frame`."""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Callable

import cv2
import numpy as np

from stripeline.proto.frame import MAX_FRAME_WIDTH, parse_frame_attachment
from stripeline.proto.signing import signed

from ..laser.peaks import PeakParams, extract_peaks

log = logging.getLogger(__name__)

PERIOD_S = 0.5          # one frame every this long at most: a view for aligning and exposure, not a video
MAX_PROFILE_POINTS = 320


def stripe_rows(image: np.ndarray, *, params: PeakParams = PeakParams(), along: str = "columns") -> np.ndarray:
    """The stripe's centre per column (row px, NaN where none) by the station's peak detector (laser.peaks)."""
    position, _ = extract_peaks(image, params, along)
    return position


def frame_message(image: np.ndarray, encoder: int, t: float, *, stripe: np.ndarray | None = None,
                  profile_x: np.ndarray | None = None, profile_z: np.ndarray | None = None,
                  along: str = "columns", max_width: int = MAX_FRAME_WIDTH) -> tuple[bytes, dict]:
    """(PNG bytes, attachment) for one frame: 8-bit grey at most `max_width` wide, the stripe in its pixels
    (stripe: centre per column, or per row when `along="rows"`, in the camera frame's pixels), the profile
    (mm, seen points only, decimated)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim != 2 or img.size == 0:
        raise ValueError(f"a sensor view frame must be a 2-D grey image, got shape {img.shape}")
    if img.dtype != np.uint8:
        # 16-bit (or float) frames to 8 bits by their own top: the stripe stays visible whatever the exposure
        top = float(np.nanmax(img)) if np.isfinite(img).any() else 0.0
        img = np.clip(np.nan_to_num(img.astype(np.float32)) * (255.0 / top if top > 0 else 0.0), 0, 255).astype(np.uint8)
    rows, cols = img.shape
    scale = min(1.0, max_width / cols)
    small = img if scale == 1.0 else cv2.resize(img, (max(1, round(cols * scale)), max(1, round(rows * scale))),
                                               interpolation=cv2.INTER_AREA)
    ok, png = cv2.imencode(".png", small)
    if not ok:
        raise ValueError("the frame could not be encoded as PNG")
    meta = {"t": float(t), "encoder": int(encoder), "shape": list(small.shape[:2]), "format": "png",
            "source_shape": [rows, cols]}
    if stripe is not None:
        pos = np.asarray(stripe, dtype=np.float64)
        idx = np.arange(len(pos), dtype=np.float64)
        # columns (rows) to keep: one per output pixel, the source sample under that pixel's centre
        n_out = max(1, round(len(pos) * scale))
        keep = np.unique(np.clip(((np.arange(n_out) + 0.5) / scale).astype(int), 0, len(pos) - 1))
        keep = keep[np.isfinite(pos[keep])]
        # pixel centres map as (i + 0.5) * scale - 0.5
        a = np.clip((idx[keep] + 0.5) * scale - 0.5, 0, None)
        b = np.clip((pos[keep] + 0.5) * scale - 0.5, 0, None)
        x, y = (a, b) if along == "columns" else (b, a)
        meta["stripe_x"] = [round(float(v), 2) for v in x]
        meta["stripe_y"] = [round(float(v), 2) for v in y]
    if profile_x is not None and profile_z is not None:
        px, pz = np.asarray(profile_x, np.float64), np.asarray(profile_z, np.float64)
        seen = np.flatnonzero(np.isfinite(px) & np.isfinite(pz))
        if len(seen) > MAX_PROFILE_POINTS:
            seen = seen[np.linspace(0, len(seen) - 1, MAX_PROFILE_POINTS).round().astype(int)]
        meta["profile_x_mm"] = [round(float(v), 3) for v in px[seen]]
        meta["profile_z_mm"] = [round(float(v), 3) for v in pz[seen]]
    return png.tobytes(), meta


class SensorView:
    """`offer(image, encoder, profile)` from the processing thread is cheap: it keeps a copy of the frame at most
    every `period` s; the sensor view's own thread extracts the stripe, downscales, encodes and calls
    `put(png, attachment_json)`. A frame offered while one waits replaces it (counted in `replaced`)."""

    def __init__(self, put: Callable[[bytes, str], None], *, key: bytes | None = None, period: float = PERIOD_S,
                 stripe: Callable[[np.ndarray], np.ndarray] = stripe_rows, along: str = "columns",
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.put = put
        self.key = key
        self.period = period
        self.stripe = stripe
        self.along = along
        self.clock = clock
        self.sent = 0
        self.replaced = 0
        self.errors = 0
        self._last = -float("inf")
        self._slot: tuple | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sensor-view", daemon=True)

    def start(self) -> "SensorView":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=3)

    def offer(self, image: np.ndarray, encoder: int, profile=None) -> bool:
        """Take this frame for the view if the last one taken is `period` s old; True when taken."""
        now = self.clock()
        if now - self._last < self.period:
            return False
        self._last = now
        x = None if profile is None else np.array(profile.x, copy=True)
        z = None if profile is None else np.array(profile.z, copy=True)
        item = (np.array(image, copy=True), int(encoder), time.time(), x, z)   # the camera may reuse its buffer
        with self._lock:
            if self._slot is not None:
                self.replaced += 1
            self._slot = item
        self._wake.set()
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(timeout=1.0)
            self._wake.clear()
            with self._lock:
                item, self._slot = self._slot, None
            if item is None or self._stop.is_set():
                continue
            image, encoder, t, x, z = item
            try:
                png, meta = frame_message(image, encoder, t, stripe=self.stripe(image), profile_x=x, profile_z=z,
                                          along=self.along)
                attachment = json.dumps(signed(meta, self.key, png), allow_nan=False)
                parse_frame_attachment(attachment)      # what goes out is what a receiver takes
                self.put(png, attachment)
                self.sent += 1
            except Exception as exc:  # a bad frame or a closing session must not end the view
                self.errors += 1
                if self.errors <= 5:
                    log.warning("sensor view frame not sent: %r", exc)

"""Simulated laser scans: paper 001's rig as a calibration, a belt whose speed wobbles, and whole recordings.

`paper_calibration()` is the station of paper 001: 752x480 camera 360 mm above the belt at 0.21 mm per
pixel, the division-model lens of its Table 2, a light sheet at 30 deg to the optical axis. A scan moves
parts past the laser at a nominal speed with a wobble (paper 001's cheap conveyor runs unevenly), the
camera free-runs at 81 fps, and each frame logs the encoder count at its exposure.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from stripeline.edge.calibration import Calibration
from stripeline.edge.recording import RecordingWriter
from .laser_parts import PartSpec
from .laser_render import LaserRenderer, RenderOptions

# Encoder count at a scan's first frame. Not 0, as on a running station, so code that takes counts for
# travel since the scan began fails the tests: a part's map y is its travel position + START_COUNT * mm_per_count.
START_COUNT = 1000


def paper_calibration(image_size=(752, 480), mm_per_px: float = 0.21, distance_mm: float = 360.0,
                      triangulation_deg: float = 30.0, mm_per_count: float = 0.05,
                      laser_offset_mm: float = 22.0, tilt_deg=(1.93, 1.23), division_kappa: float = -0.244) -> dict:
    """calibration.json contents for the paper-001 rig (image_size and mm_per_px scale the camera).

    The paper's kappa = -858.478 1/m^2 at f = 16.86 mm is -0.244 in normalised coordinates. The sheet meets
    the belt `laser_offset_mm` down the image from its centre, so stripes on tall parts stay in view.
    """
    width, height = image_size
    f = distance_mm / mm_per_px
    # Camera tilted slightly (paper Table 3): belt normal not quite along the optical axis.
    tx, ty = (math.radians(a) for a in tilt_deg)
    normal = np.array([math.sin(ty), -math.sin(tx), -1.0])
    normal /= np.linalg.norm(normal)
    d_belt = float(normal @ np.array([0.0, 0.0, distance_mm]))
    alpha = math.radians(triangulation_deg)
    # Sheet containing the camera x axis direction, at alpha to the optical axis, crossing the belt
    # laser_offset_mm from the image centre.
    laser_normal = np.array([0.0, -math.cos(alpha), math.sin(alpha)])
    crossing = np.array([0.0, laser_offset_mm, distance_mm])
    motion = np.array([0.0005, 1.0, 0.0])
    motion -= (motion @ normal) * normal
    motion *= mm_per_count / np.linalg.norm(motion)
    return {
        "image_size": [int(width), int(height)],
        "camera_matrix": [[f, 0.0, width / 2 - 0.3], [0.0, f, height / 2 + 0.6], [0.0, 0.0, 1.0]],
        "dist_coeffs": [0.0, 0.0, 0.0, 0.0, 0.0],
        "distortion_model": "division",
        "division_kappa": division_kappa,
        "laser_plane": {"normal": laser_normal.tolist(), "d": float(laser_normal @ crossing)},
        "belt_plane": {"normal": normal.tolist(), "d": d_belt},
        "motion_per_count": motion.tolist(),
        "quality": {"source": "stripeline.sim.laser_scene.paper_calibration"},
    }


def paper_parts(start_mm: float = 30.0, gap_mm: float = 22.0, extras: bool = True) -> list[PartSpec]:
    """Paper 001's three black cylinders (flat, low-slope, steep-slope tops), then a box and a dome."""
    parts = [
        PartSpec("cylinder", x_mm=-8.0, y_mm=0.0, radius_mm=18.0, height_mm=20.0),
        PartSpec("cylinder", x_mm=6.0, y_mm=0.0, radius_mm=18.0, height_mm=22.0, slope_deg=14.0, slope_dir_deg=30.0),
        PartSpec("cylinder", x_mm=0.0, y_mm=0.0, radius_mm=18.0, height_mm=24.0, slope_deg=33.0, slope_dir_deg=200.0),
    ]
    if extras:
        parts += [
            PartSpec("box", x_mm=-5.0, y_mm=0.0, width_mm=40.0, length_mm=26.0, height_mm=15.0, angle_deg=20.0),
            PartSpec("dome", x_mm=10.0, y_mm=0.0, radius_mm=17.0, height_mm=9.0),
        ]
    placed, y = [], start_mm
    for part in parts:
        x0, x1, y0, y1 = part.bounds()
        y += (y1 - y0) / 2
        placed.append(PartSpec(**{**part.__dict__, "y_mm": y}))
        y += (y1 - y0) / 2 + gap_mm
    return placed


@dataclass(frozen=True)
class BeltMotion:
    """Belt speed over time: nominal speed with a slow wobble of +-`wobble` (a fraction of nominal)."""

    speed_mm_s: float = 20.0
    wobble: float = 0.3
    period_s: float = 1.7
    seed: int = 0

    def positions(self, t_s: np.ndarray) -> np.ndarray:
        """Belt travel (mm) at times t_s (s), integrated from the speed profile."""
        rng = np.random.default_rng(self.seed)
        phase = rng.uniform(0, 2 * np.pi, 2)
        # two incommensurate sines scaled to reach exactly +-wobble at their joint extremes
        w1, w2 = 0.7 * self.wobble, 0.3 * self.wobble
        p1, p2 = self.period_s, self.period_s * 0.37
        v = self.speed_mm_s
        return v * (t_s + w1 * p1 / (2 * np.pi) * (np.cos(phase[0]) - np.cos(2 * np.pi * t_s / p1 + phase[0]))
                    + w2 * p2 / (2 * np.pi) * (np.cos(phase[1]) - np.cos(2 * np.pi * t_s / p2 + phase[1])))


def scan_frames(calibration: dict, parts, motion: BeltMotion = BeltMotion(), fps: float = 81.0,
                length_mm: float | None = None, start_count: int = START_COUNT, options: RenderOptions = RenderOptions(),
                seed: int = 0):
    """Yield (t_us, encoder, frame, belt travel mm) for a scan that carries every part past the laser.

    Parts are placed by belt travel; the encoder starts at `start_count`, so in the pipeline's map frame
    (y = encoder * mm_per_count) a part's y is its travel position plus start_count * mm_per_count.
    """
    calib = Calibration.from_dict(calibration)
    renderer = LaserRenderer(calib, options)
    rng = np.random.default_rng(seed)
    mm_per_count = calib.mm_per_count
    if length_mm is None:
        length_mm = max(p.bounds()[3] for p in parts) + 25.0
    # Timestamps (with a little trigger jitter) until the belt has travelled length_mm.
    t = np.arange(0, int(length_mm / (motion.speed_mm_s * (1 - motion.wobble)) * fps) + 2) / fps
    position = motion.positions(t)
    t = t[position <= length_mm]
    position = position[: len(t)]
    for i, (ts, pos) in enumerate(zip(t, position)):
        # The encoder counts whole pulses; the renderer uses the true position.
        encoder = start_count + int(math.floor(pos / mm_per_count))
        frame = renderer.render(pos, parts, rng)
        yield int(round(ts * 1e6)), encoder, frame, pos


def write_scan(out_dir, calibration: dict, parts, motion: BeltMotion = BeltMotion(), fps: float = 81.0,
               length_mm: float | None = None, start_count: int = START_COUNT, options: RenderOptions = RenderOptions(),
               seed: int = 0, progress: bool = False) -> dict:
    """Write a complete recording (frames, frames.csv, calibration.json, truth.json); returns the truth."""
    truth = {
        "source": "stripeline.sim.laser_scene",
        "start_count": start_count,
        # add to a part's y (belt travel) to get its y in the pipeline's map frame
        "map_offset_mm": start_count * Calibration.from_dict(calibration).mm_per_count,
        "mm_per_count": Calibration.from_dict(calibration).mm_per_count,
        "motion": motion.__dict__,
        "fps": fps,
        "parts": [dict(id=i + 1, **p.truth()) for i, p in enumerate(sorted(parts, key=lambda p: p.bounds()[2]))],
    }
    n = 0
    with RecordingWriter(out_dir, calibration=calibration, meta={"source": "stripeline.sim.laser_scene", "laser_channel": "red"}) as writer:
        for t_us, encoder, frame, _ in scan_frames(calibration, parts, motion, fps, length_mm, start_count, options, seed):
            writer.write(frame, t_us, encoder)
            n += 1
            if progress and n % 100 == 0:
                print(f"sim: {n} frames", file=sys.stderr)
        truth["frames"] = n
        writer.write_truth(truth)
    return truth

"""`stripeline replay`: a scan recording in, scan.json + height map (+ heightmap.png) + point cloud + one STL per part out.

Also takes a still pair (a folder with NAME.png laser-off and NAME_laser.png laser-on, like the ITI
step-board data): without a calibration there is nothing to triangulate, so it writes the extracted
centre line in pixels (centreline.csv) from the laser-on minus laser-off difference.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from .calibration import Calibration
from .errors import RecordingError
from .recording import Recording, to_laser_image
from .laser.export import part_stl
from .laser.peaks import PeakExtractor, PeakParams
from .laser.picture import write_heightmap_png
from .laser.scan import ScanParams
from .learn.classifier import build_classifier
from .oneshot.ply import write_ply
from .parts.inspect import BATCH, inspect_frames
from .parts.recipe import Recipe

CONSISTENT_WITHIN = 0.10  # paper 001's check: the belt speed stays within +-10 % of its mean
SPEED_WINDOW_S = 0.25  # speeds are measured over this long (encoder counts are coarse per frame)


def belt_velocity(records, mm_per_count: float) -> dict:
    """Mean, min and max belt speed (mm/s) from the frame log, and whether it kept within +-10 % of the mean."""
    t = np.array([r.t_us for r in records], dtype=np.float64) * 1e-6
    pos = np.array([r.encoder for r in records], dtype=np.float64) * mm_per_count
    if len(t) < 2 or t[-1] <= t[0]:
        return {"mean_mm_s": 0.0, "min_mm_s": 0.0, "max_mm_s": 0.0, "consistent": False}
    mean = (pos[-1] - pos[0]) / (t[-1] - t[0])
    # windowed speeds: from each frame to the first frame at least SPEED_WINDOW_S later
    j = np.searchsorted(t, t + SPEED_WINDOW_S)
    ok = j < len(t)
    if ok.any():
        speeds = (pos[j[ok]] - pos[ok]) / (t[j[ok]] - t[ok])
    else:
        speeds = np.array([mean])
    lo, hi = float(speeds.min()), float(speeds.max())
    consistent = bool(mean > 0 and lo >= (1 - CONSISTENT_WITHIN) * mean and hi <= (1 + CONSISTENT_WITHIN) * mean)
    return {"mean_mm_s": float(mean), "min_mm_s": lo, "max_mm_s": hi, "consistent": consistent}


class Progress:
    """Progress on stderr: a line per ~5 % for long runs (nothing for short ones)."""

    def __init__(self, total: int, enabled: bool = True, label: str = "replay") -> None:
        self.total, self.label = total, label
        self.enabled = enabled and total >= 200
        self.step = max(1, total // 20)
        self.start = time.monotonic()

    def update(self, done: int) -> None:
        if self.enabled and (done % self.step < BATCH or done == self.total):
            rate = done / max(time.monotonic() - self.start, 1e-9)
            print(f"{self.label}: {done}/{self.total} frames ({rate:.0f} frames/s)", file=sys.stderr, flush=True)


def replay(rec_dir, out_dir, recipe_path=None, progress: bool = True, params: ScanParams = ScanParams(),
           calibration_path=None) -> dict:
    """Reconstruct a recording (or a still pair) into out_dir; returns the scan.json contents."""
    rec_dir, out_dir = Path(rec_dir), Path(out_dir)
    if rec_dir.is_dir() and not (rec_dir / "frames.csv").exists() and find_still_pair(rec_dir):
        return replay_still_pair(rec_dir, out_dir)
    recording = Recording(rec_dir)
    calibration = Calibration.load(calibration_path or recording.calibration_path)
    recipe = Recipe.load(recipe_path) if recipe_path else Recipe.default()
    classifier = build_classifier(recipe)  # a bad model file fails here, before any frame is read
    width, height = calibration.image_size
    first = recording.load_frame(0)
    if first.shape != (height, width):
        raise RecordingError(f"{recording.frame_path(recording.records[0].index)}: frame is {first.shape[1]}x{first.shape[0]} "
                             f"but calibration.json says image_size {width}x{height}")
    out_dir.mkdir(parents=True, exist_ok=True)
    meter = Progress(len(recording), progress)
    cloud = []

    def keep(profiles) -> None:
        for profile in profiles:
            v = profile.valid
            cloud.append(np.column_stack([profile.x[v], profile.y[v], profile.z[v]]).astype(np.float32))
        meter.update(len(cloud))

    frames = ((image, record.encoder) for record, image in recording.iter_frames())
    result = inspect_frames(frames, calibration, recipe, classifier, params=params, on_profiles=keep)
    builder, parts = result.builder, result.parts
    result.heightmap.save(out_dir)
    write_heightmap_png(out_dir / "heightmap.png", result.heightmap.z, [
        (_full_mask(part, result.heightmap.z.shape), part.record["id"], part.record["class"]) for part in parts])
    write_ply(out_dir / "cloud.ply", np.vstack(cloud) if cloud else np.zeros((0, 3), np.float32),
              comment="stripeline laser scan, map frame, mm")
    for part in parts:
        part_stl(out_dir / f"part-{part.record['id']}.stl", part.patch, part.region.mask, part.origin_mm, part.pitch_mm)
    scan = {
        "frames": len(recording),
        "profiles": int(sum(1 for z in builder.profile_spans()[2] if np.isfinite(z).any())),
        "points": int(sum(len(c) for c in cloud)),
        "velocity": belt_velocity(recording.records, calibration.mm_per_count),
        "recipe": recipe.name,
        "parts": [{**p.record, **(p.fit or {})} for p in parts],
    }
    if recording.colour_records:
        _replay_colour(recording, calibration, recipe, classifier, builder, scan)
    (out_dir / "scan.json").write_text(json.dumps(scan, indent=2) + "\n")
    return scan


COLOUR_MATCH_MM = 10.0   # a colour shot's part and a laser part whose centroids are this close are one part


def _replay_colour(recording, calibration, recipe, classifier, builder, scan: dict) -> None:
    """The recording's colour shots (docs/recording.md) through the station's colour head: scan.json gets
    `colour_shots` (each shot's count and result or reason) and each laser part the colour head also measured
    its `heads`/`agreement`/`disagree` (or `missing_head`), as in the part message (proto/zenoh.md)."""
    from types import SimpleNamespace

    from .colour.head import ColourHead
    from .colour.rig import ColourRig
    from .daemon.colour_measure import ColourMeasurer
    from .daemon.heads import join_record
    from .oneshot.transitions import transition_pattern

    rig = ColourRig.from_calibration(calibration)
    if rig is None:
        scan["colour_note"] = ("the recording has colour shots but its calibration no 'colour_head' section: not "
                               "reconstructed (run `stripeline calibrate colour-rig`)")
        return
    pw, ph = rig.procam.projector.size
    head = ColourHead(rig, transition_pattern(proj_width=pw, proj_height=ph), pitch_mm=builder.pitch,
                      x_range=(float(builder.grid_x[0]), float(builder.grid_x[-1])))
    measure = ColourMeasurer(head, SimpleNamespace(current=lambda: (recipe, classifier)))
    shots = [measure(recording.load_colour(i), r.encoder) for i, r in enumerate(recording.colour_records)]
    scan["colour_shots"] = [{"index": r.index, "capture_count": s.capture_count, "points": s.points,
                             **({"measured": True, **s.measurements} if s.measurements else
                                {"measured": False, "reason": s.reason})}
                            for r, s in zip(recording.colour_records, shots)]
    measured = [s for s in shots if s.measurements and "centroid_mm" in s.measurements]
    for i, part in enumerate(scan["parts"]):
        y = part["centroid_mm"]
        near = [s for s in measured if np.hypot(*np.subtract(s.measurements["centroid_mm"], y)) <= COLOUR_MATCH_MM]
        shot = min(near, key=lambda s: np.hypot(*np.subtract(s.measurements["centroid_mm"], y)), default=None)
        scan["parts"][i] = join_record(part, shot, recipe.heads, "no colour shot measured this part (colour_shots "
                                                                 "says what each shot saw)")


def _full_mask(part, shape) -> np.ndarray:
    """A part's footprint as a mask over the whole height map."""
    mask = np.zeros(shape, dtype=bool)
    mask[part.region.rows, part.region.cols] = part.region.mask
    return mask


# ---- still pairs (laser off / on) ---------------------------------------------------------------

def find_still_pair(folder: Path):
    """(laser_off, laser_on) PNG paths for NAME.png + NAME_laser.png in folder, or None."""
    for on in sorted(folder.glob("*_laser.png")):
        off = on.with_name(on.name[: -len("_laser.png")] + ".png")
        if off.is_file():
            return off, on
    return None


STILL_PARAMS = PeakParams(min_level=20.0, half_window=5, max_sigma_px=4.0)


def still_pair_centreline(off_path: Path, on_path: Path, params: PeakParams = STILL_PARAMS, smooth=(5, 9)):
    """Sub-pixel laser centre from laser-on minus laser-off (red channel): (line index, position, quality).

    The line's orientation is found by trying both: a mostly vertical line is extracted per row. A still
    has time for what a live frame has not: the difference is smoothed with a Gaussian `smooth` =
    (across, along the line) pixels wide, which averages laser speckle along the line before the CoG.
    """
    images = []
    for path in (off_path, on_path):
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise RecordingError(f"{path}: not a readable PNG")
        images.append(to_laser_image(image, "red"))
    off, on = images
    if off.shape != on.shape:
        raise RecordingError(f"{on_path}: {on.shape} does not match the laser-off image {off.shape}")
    # the difference keeps only the laser: board print and room light cancel
    diff = cv2.subtract(on, off)
    # Both orientations; the line runs the way that finds a clean stripe in the larger share of lines.
    best = None
    across, length = smooth
    for along in ("columns", "rows"):
        # cv2 kernel sizes are (width, height): a line across the image runs along x
        img = cv2.GaussianBlur(diff, (length, across) if along == "columns" else (across, length), 0)
        img = np.ascontiguousarray(cv2.transpose(img)) if along == "rows" else img
        position, quality = PeakExtractor(img.shape, img.dtype, params)(img)
        share = float(np.isfinite(position).mean())
        if best is None or share > best[0]:
            best = (share, along, position, quality)
    return best[1], best[2], best[3]


def replay_still_pair(folder: Path, out_dir: Path) -> dict:
    off, on = find_still_pair(folder)
    along, position, quality = still_pair_centreline(off, on)
    out_dir.mkdir(parents=True, exist_ok=True)
    valid = np.isfinite(position)
    with (out_dir / "centreline.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["u", "v", "quality"])
        for i in np.flatnonzero(valid):
            u, v = (float(position[i]), float(i)) if along == "rows" else (float(i), float(position[i]))
            writer.writerow([f"{u:.3f}", f"{v:.3f}", f"{float(quality[i]):.3f}"])
    scan = {
        "frames": 1,
        "profiles": 1,
        "mode": "still-pair",
        "calibrated": False,
        "laser_off": off.name,
        "laser_on": on.name,
        "line_along": along,
        "points": int(valid.sum()),
        "parts": [],
        "note": "no calibration.json: centre line in pixels only (centreline.csv); nothing triangulated",
    }
    (out_dir / "scan.json").write_text(json.dumps(scan, indent=2) + "\n")
    return scan

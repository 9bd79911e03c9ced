"""Envelope scans through the pipeline as a user runs it, and the pipeline's parts and height map against the truth.

`run_pipeline` calls what `stripeline replay` calls (parts.inspect.inspect_frames with the recording's
calibration read as the file it is, the default recipe and its classifier) on the frames in memory;
`replay_recording` writes the recording and runs replay itself. `compare_parts` pairs each true part with
the measured part nearest to its centroid; `cells_above_truth` finds height-map cells standing more than
a tolerance above the true surface anywhere near them (the step band, `step_band`: one map column plus one
encoder count across the belt; along it, half the sheet's sweep between two frames as well).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .render import EnvelopeScan, write_recording

TARGETS = {"max_height_mm": 0.15, "volume_mm3": 0.03, "footprint_mm2": 0.03, "top_range_mm": 0.3}
RELATIVE = ("volume_mm3", "footprint_mm2")
PAIR_WITHIN_MM = 10.0  # a measured part further from the true centroid is not that part
CLASS_MARGIN_MM = 0.3  # parts at least this far (top range) from a class border must be classed right


@dataclass
class PipelineResult:
    parts: list  # the scan.json part records
    z: np.ndarray  # the height map (NaN unseen)
    xs: np.ndarray
    ys: np.ndarray
    pitch: float


def run_pipeline(scan: EnvelopeScan) -> PipelineResult:
    """The frames through the pipeline exactly as replay runs them (frames in memory, no PNG round trip)."""
    from stripeline.edge.calibration import Calibration
    from stripeline.edge.learn.classifier import build_classifier
    from stripeline.edge.parts.inspect import inspect_frames
    from stripeline.edge.parts.recipe import Recipe

    calibration = Calibration.from_dict(json.loads(json.dumps(scan.calibration)), source="envelope calibration")
    recipe = Recipe.default()
    frames = ((frame, encoder) for frame, (_, encoder) in zip(scan.frames, scan.records))
    result = inspect_frames(frames, calibration, recipe, build_classifier(recipe))
    hm = result.heightmap
    return PipelineResult([p.record for p in result.parts], hm.z, hm.xs, hm.ys, float(hm.pitch[0]))


def replay_recording(scan: EnvelopeScan, folder) -> PipelineResult:
    """write_recording, then `stripeline replay` (edge.replay.replay) and its outputs read back from disk."""
    import cv2
    from stripeline.edge.replay import replay

    folder = Path(folder)
    rec = write_recording(scan, folder / "recording")
    out = folder / "out"
    scan_json = replay(rec, out, progress=False)
    z = cv2.imread(str(out / "heightmap.tiff"), cv2.IMREAD_UNCHANGED)
    meta = json.loads((out / "heightmap.json").read_text())
    (x0, y0), (px, py) = meta["origin_mm"], meta["pitch_mm"]
    xs = x0 + px * np.arange(z.shape[1])
    ys = y0 + py * np.arange(z.shape[0])
    return PipelineResult(scan_json["parts"], z, xs, ys, float(px))


def compare_parts(truth: dict, result: PipelineResult) -> list[dict]:
    """Per true part: the paired measured record's errors (None where no part was found near it)."""
    rows = []
    measured = list(result.parts)
    for part in truth["parts"]:
        cx, cy = part["centroid_mm"]
        best, best_d = None, math.inf
        for record in measured:
            mx, my = record["centroid_mm"]
            d = math.hypot(mx - cx, my - cy)
            if d < best_d:
                best, best_d = record, d
        row = {"id": part["id"], "kind": part["kind"], "truth": part, "measured": None, "errors": {},
               "class_ok": None, "class_checked": part["border_mm"] >= CLASS_MARGIN_MM}
        if best is not None and best_d <= PAIR_WITHIN_MM:
            row["measured"] = best
            for key in TARGETS:
                err = float(best[key]) - float(part[key])
                row["errors"][key] = err / float(part[key]) if key in RELATIVE else err
            row["class_ok"] = best["class"] == part["class"]
            row["centroid_error_mm"] = best_d
        rows.append(row)
    return rows


def part_failures(row: dict, *, check_top_range_curved: bool = False) -> list[str]:
    """What is out of tolerance for one compared part (empty: all within the issue's targets)."""
    t = row["truth"]
    if row["measured"] is None:
        return [f"no measured part within {PAIR_WITHIN_MM} mm of the true centroid {t['centroid_mm']}"]
    out = []
    m = row["measured"]
    for key, tol in TARGETS.items():
        if key == "top_range_mm" and not t["planar_top"] and not check_top_range_curved:
            continue
        err = row["errors"][key]
        if abs(err) > tol:
            unit = "%" if key in RELATIVE else " mm"
            shown = err * 100 if key in RELATIVE else err
            limit = tol * 100 if key in RELATIVE else tol
            out.append(f"{key}: measured {m[key]:.3f}, true {t[key]:.3f} (error {shown:+.2f}{unit}, limit {limit:g}{unit})")
    if row["class_checked"] and not row["class_ok"]:
        out.append(f"class: measured {m['class']!r}, true {t['class']!r} (top range {t['top_range_mm']:.2f} mm, "
                   f"{t['border_mm']:.2f} mm from a border)")
    return out


def describe(scene, row: dict) -> str:
    t = row["truth"]
    spec = t["spec"]
    shape = (f"r={spec['radius_mm']:.1f}" if t["kind"] in ("cylinder", "dome", "cap")
             else f"{spec['width_mm']:.1f}x{spec['length_mm']:.1f}@{spec['angle_deg']:.0f}deg")
    top = (f"tilt {spec['tilt_deg']:.1f}deg az {spec['azimuth_deg']:.0f}deg" if t["planar_top"]
           else f"+ spherical cap {spec['cap_mm']:.1f}" if t["kind"] == "dome" else "sphere cap")
    return (f"seed {scene.seed} part {row['id']} {t['kind']} {shape} h={spec['height_mm']:.1f} {top} "
            f"albedo {spec['albedo']:.2f}{' specular' if spec['specular'] else ''}; belt {scene.speed_mm_s:.0f} mm/s "
            f"+-{scene.wobble * 100:.0f}%, {scene.fps:.0f} fps, noise {scene.noise_dn:.1f} DN, ambient {scene.ambient_dn:.0f} DN")


def step_band(scan: EnvelopeScan, pitch: float) -> tuple[float, float]:
    """Half-widths (x, y) in mm of the band round a cell where the true surface may stand higher than the cell.

    Across the belt (x) a step is sharp to one map column; the encoder's rounding (one count) moves each profile
    along y. Along y a scanner sees the belt only where the sheet falls in each frame: a step between two
    frames' profiles can be placed no better than half the sheet's sweep between them, which is the belt's
    travel between the frames times the sweep factor 1 / (1 - tan(sheet) tan(tilt)) of the steepest top facing
    the light (35 deg: 2.4x).
    """
    travel = np.diff(scan.travel_mm) if len(scan.travel_mm) > 1 else np.zeros(1)
    theta = math.radians(scan.scene.sheet_deg)
    sweep = 1.0 / (1.0 - math.tan(theta) * math.tan(math.radians(35.0)))
    base = pitch + scan.scene.mm_per_count
    return base, base + 0.5 * sweep * float(travel.max())


def cells_above_truth(scan: EnvelopeScan, result: PipelineResult, tolerance_mm: float = 1.0) -> dict:
    """Height-map cells more than `tolerance_mm` above the highest true surface within the step band round them
    (step_band: one column across, half a frame's sweep along the belt)."""
    from scipy import ndimage

    z = result.z
    rows, cols = np.nonzero(np.isfinite(z))
    x, y, zz = result.xs[cols], result.ys[rows], z[rows, cols].astype(float)
    bx, by = step_band(scan, result.pitch)
    highest = np.zeros(len(x))
    h = 0.07  # raster of the true surface round each part; its max filter is the band's highest point
    for part in scan.scene.parts:
        x0, x1, y0, y1 = part.bounds()
        x0, x1, y0, y1 = x0 - bx - 2 * h, x1 + bx + 2 * h, y0 - by - 2 * h, y1 + by + 2 * h
        near = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        if not near.any():
            continue
        gx = x0 + h * np.arange(int(math.ceil((x1 - x0) / h)) + 1)
        gy = y0 + h * np.arange(int(math.ceil((y1 - y0) / h)) + 1)
        raster = scan.height_at(gx[None, :], gy[:, None])
        band = ndimage.maximum_filter(raster, size=(2 * int(math.ceil(by / h)) + 1, 2 * int(math.ceil(bx / h)) + 1),
                                      mode="nearest")
        i = np.clip(np.rint((y[near] - y0) / h).astype(int), 0, len(gy) - 1)
        j = np.clip(np.rint((x[near] - x0) / h).astype(int), 0, len(gx) - 1)
        highest[near] = np.maximum(highest[near], band[i, j])
    bad = zz > highest + tolerance_mm
    worst = int(np.argmax(zz - highest)) if len(zz) else 0
    return {
        "cells": int(len(zz)),
        "above": int(bad.sum()),
        "band_mm": [float(bx), float(by)],
        "worst_mm": float((zz - highest)[worst]) if len(zz) else 0.0,
        "worst_at_mm": [float(x[worst]), float(y[worst])] if len(zz) else [0.0, 0.0],
        "examples": [[float(a), float(b), float(c), float(d)] for a, b, c, d in
                     zip(x[bad][:5], y[bad][:5], zz[bad][:5], highest[bad][:5])],
    }

"""Issue 10's acceptance: 30 seeded random envelope scenes, rendered by the independent oracle, through the pipeline.

Per part: max height within 0.15 mm, volume and footprint within 3 %, top_range_mm within 0.3 mm (planar tops;
curved tops are drawn >= 1.5 mm from the class borders and checked by class), the class right for every part at
least 0.3 mm (of top range) from a border; per map: no cell more than 1 mm above the true surface outside the
step band (one map column plus one encoder count round each cell). The truth's definitions (footprint above the
recipe's 0.25 mm rim, ...) are in stripeline.sim.envelope.scene. Each scene runs once (render, then the functions
replay calls, frames in memory); one more goes through write_recording and `stripeline replay` as a user runs it.
"""

import functools

import numpy as np
import pytest

from stripeline.sim.envelope import random_scene, render_scan
from stripeline.sim.envelope.compare import (cells_above_truth, compare_parts, describe, part_failures, replay_recording,
                                             run_pipeline)

SEEDS = list(range(30))

# Every seed is a plain test: a pipeline change that breaks one of them is a regression. (The last ones to pass: seeds
# 2 and 10, cylinders with ~34 deg tops whose low end is the laser-shadowed trailing rim, read top range +0.59/+0.37 mm
# until the shadow side's circle, parts.rim.shadow_circle: -0.06/-0.03 mm; seeds 2, 23 and 24 each had one map cell at
# 1.01-1.34 mm, stripes a part cut from the camera's view, until laser/occlusion.py dropped them.)


@functools.lru_cache(maxsize=None)
def scene_result(seed: int):
    """(scan without its frames, pipeline result): each scene is rendered and reconstructed once per session."""
    scan = render_scan(random_scene(seed))
    result = run_pipeline(scan)
    scan.frames = []  # 30 scans of frames would hold ~1.5 GB
    return scan, result


@pytest.mark.parametrize("seed", SEEDS)
def test_envelope_parts_measured_within_targets(seed):
    scan, result = scene_result(seed)
    rows = compare_parts(scan.truth, result)
    problems = []
    for row in rows:
        failures = part_failures(row)
        if failures:
            problems.append(describe(scan.scene, row) + "\n    " + "\n    ".join(failures))
    assert not problems, f"seed {seed}: {len(problems)} of {len(rows)} parts out of tolerance:\n" + "\n".join(problems)
    # no extra parts either (noise or a shadow's edge taken for a part)
    assert len(result.parts) == len(rows), (f"seed {seed}: {len(result.parts)} parts measured, {len(rows)} on the belt: "
                                            f"{[p['centroid_mm'] for p in result.parts]}")


@pytest.mark.parametrize("seed", SEEDS)
def test_envelope_map_never_above_the_true_surface(seed):
    scan, result = scene_result(seed)
    cells = cells_above_truth(scan, result, tolerance_mm=1.0)
    assert cells["cells"] > 1000, f"seed {seed}: the height map is nearly empty ({cells['cells']} cells)"
    assert cells["above"] == 0, (
        f"seed {seed}: {cells['above']} of {cells['cells']} cells stand more than 1 mm above the true surface "
        f"(worst {cells['worst_mm']:.2f} mm at map x, y = {cells['worst_at_mm'][0]:.2f}, {cells['worst_at_mm'][1]:.2f}); "
        f"examples [x, y, measured z, highest true z near]: {np.round(cells['examples'], 2).tolist()}")


def test_envelope_recording_replays_as_in_memory(tmp_path):
    """The user's path: write_recording, then `stripeline replay` on the folder, gives what the in-memory run gives."""
    seed = SEEDS[0]
    scan = render_scan(random_scene(seed))
    on_disk = replay_recording(scan, tmp_path)
    in_memory = run_pipeline(scan)
    assert (tmp_path / "recording" / "truth.json").is_file()
    assert len(on_disk.parts) == len(in_memory.parts)
    for a, b in zip(on_disk.parts, in_memory.parts):
        for key in ("max_height_mm", "volume_mm3", "footprint_mm2", "top_range_mm"):
            assert a[key] == pytest.approx(b[key], rel=1e-5, abs=1e-4), key
        assert a["class"] == b["class"]
    assert on_disk.z.shape == in_memory.z.shape
    both = np.isfinite(on_disk.z) & np.isfinite(in_memory.z)
    assert np.array_equal(np.isfinite(on_disk.z), np.isfinite(in_memory.z))
    assert np.max(np.abs(on_disk.z[both] - in_memory.z[both])) < 1e-4

"""The colour head's shot measured and classified like a laser part: stripeline.edge.colour in, ColourShot out."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..calibration import Calibration
from ..errors import CalibrationError
from ..parts.classifier import decide
from ..parts.inspect import PART_FIELDS
from .colour_head import ColourShot
from .pipeline import LaserPipeline

# what a colour head's record keeps (the laser's own fields: encoder spans, ids are the laser's or the store's)
COLOUR_FIELDS = tuple(k for k in PART_FIELDS if k not in ("id", "encoder_span"))


class ColourMeasurer:
    """`(image, capture_count) -> ColourShot`: stripeline.edge.colour.head.ColourHead reconstructs the shot onto
    the laser map's grid and measures it with the laser's measurement code; the class and the pass/fail verdict
    come from the laser pipeline's own recipe and classifier (the same rules for both heads, reloaded with it)."""

    def __init__(self, head, pipeline: LaserPipeline) -> None:
        self.head = head
        self.pipeline = pipeline

    @classmethod
    def for_station(cls, calibration: Calibration, pipeline: LaserPipeline, *, pattern: str | None = None,
                    where: str = "station config") -> "ColourMeasurer":
        """The colour head of a station whose calibration holds its rig (`stripeline calibrate colour-rig`)."""
        from ..colour.head import ColourHead
        from ..colour.rig import ColourRig
        from ..oneshot.single import load_pattern
        from ..oneshot.transitions import transition_pattern

        rig = ColourRig.from_calibration(calibration)
        if rig is None:
            raise CalibrationError(f"{where}: [colour] is set but the calibration has no 'colour_head' section; "
                                   f"run `stripeline calibrate colour-rig` (docs/colour.md)")
        pw, ph = rig.procam.projector.size
        pat = load_pattern(Path(pattern)) if pattern else transition_pattern(proj_width=pw, proj_height=ph)
        grid = pipeline.builder.grid_x        # the laser map's columns: the colour map's are the same cells
        x_range = (float(grid[0]), float(grid[-1]))
        return cls(ColourHead(rig, pat, pitch_mm=pipeline.builder.pitch, x_range=x_range), pipeline)

    @property
    def offset_counts(self) -> int:
        """Counts from a part's centre under the laser line to its centre under the colour head (calibrated)."""
        return int(round(self.head.rig.offset_counts))

    def __call__(self, image: np.ndarray, capture_count: int) -> ColourShot:
        recipe, classifier = self.pipeline.current()
        res = self.head.process(image, int(capture_count), segmentation=recipe.segmentation)
        cloud = res.cloud if res.cloud is not None and len(res.cloud) else None
        if not res.ok:
            return ColourShot(int(capture_count), None, res.message or f"colour head: {res.reason}",
                              points=res.points, cloud=cloud)
        m, hm, region = res.measurements, res.heightmap, res.region
        patch = np.asarray(region.patch(hm), dtype=np.float32).copy()
        verdict = classifier.classify(m, patch, hm.pitch)
        record = {"class": verdict.class_name, "decision": decide(recipe, m, verdict),
                  **{k: m[k] for k in COLOUR_FIELDS if k in m},
                  "probability": float(verdict.probability), "model_id": verdict.model_id,
                  "failed_limits": recipe.limit_failures(m, verdict.class_name)}
        record = {k: (float(v) if isinstance(v, (np.floating, np.integer)) else v) for k, v in record.items()}
        if "centroid_mm" in record:                 # JSON takes no numpy scalars
            record["centroid_mm"] = [float(v) for v in record["centroid_mm"]]
        meta = {"pitch_mm": [float(p) for p in hm.pitch],
                "origin_mm": [float(hm.xs[region.cols.start]), float(hm.ys[region.rows.start])],
                "units": "mm above the belt", "frame": "belt-fixed map frame (docs/laser.md)", "head": "colour",
                "hit_rate": round(float(res.hit_rate), 4)}
        return ColourShot(int(capture_count), record, None, points=res.points, heightmap=patch, hm_meta=meta,
                          cloud=cloud)

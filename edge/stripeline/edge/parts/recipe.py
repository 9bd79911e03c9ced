"""Inspection recipes (TOML): segmentation settings, classes with bounds on measurements, pass/fail limits.

    name = "..."; classifier = "rules" | "model.onnx" (relative to the recipe file)
    [segmentation] threshold_mm, edge_mm, min_area_mm2, gap_mm, padding_mm
    [[class]] name = "flat"; <measurement> = { min = .., max = .. } ...; optional [class.limits]
    [limits] <measurement> = { min = .., max = .. }   (every part)
    [heads] class_head = "laser" | "colour" | "both"; max_height_tol_mm, volume_tol_pct, top_range_tol_mm
            (a station with both heads: which names the class, and when the two disagree)

Bounds: min inclusive, max exclusive. The default recipe ships in the package (default_recipe.toml).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ..errors import RecipeError
from ..files import read_toml
from .classes import UNKNOWN
from .segment import SegmentParams

# Segmentation lengths and areas beyond this are no belt's (a typo, or nan/inf from TOML).
MAX_SEGMENTATION_MM = 1e6

MEASUREMENTS = ("max_height_mm", "mean_height_mm", "top_range_mm", "slope_deg", "volume_mm3", "footprint_mm2")


@dataclass(frozen=True)
class Bound:
    minimum: float = -math.inf
    maximum: float = math.inf

    def holds(self, value: float) -> bool:
        return self.minimum <= value < self.maximum


@dataclass(frozen=True)
class ClassRule:
    name: str
    bounds: dict[str, Bound]
    limits: dict[str, Bound] = field(default_factory=dict)

    def matches(self, measurements: dict) -> bool:
        return all(b.holds(measurements[m]) for m, b in self.bounds.items())


CLASS_HEADS = ("laser", "colour", "both")


@dataclass(frozen=True)
class HeadSettings:
    """[heads]: which head's measurements name the class (both: the two must name the same class, else the
    part fails), and how far the colour head may differ from the laser before the part is flagged `disagree`."""

    class_head: str = "laser"
    max_height_tol_mm: float = 0.5      # the colour head's target is 0.3 mm (issue 14): a margin over it
    volume_tol_pct: float = 5.0         # ... and 3 % of volume
    top_range_tol_mm: float = 1.5

    @classmethod
    def from_dict(cls, table, where: str) -> "HeadSettings":
        if not isinstance(table, dict):
            raise RecipeError(f"{where}: [heads] must be a table")
        known = {f for f in cls.__dataclass_fields__}
        for k, v in table.items():
            if k not in known:
                raise RecipeError(f"{where}: [heads] has no setting '{k}' (known: {', '.join(sorted(known))})")
            if k == "class_head":
                if v not in CLASS_HEADS:
                    raise RecipeError(f"{where}: [heads] class_head must be one of {', '.join(CLASS_HEADS)}, "
                                      f"got {v!r:.60}")
            elif _as_float(v) is None or not 0 <= _as_float(v) <= MAX_SEGMENTATION_MM:
                raise RecipeError(f"{where}: [heads] {k} must be a number 0..{MAX_SEGMENTATION_MM:g}, got {v!r:.60}")
        return cls(**{k: (v if k == "class_head" else float(v)) for k, v in table.items()})


@dataclass(frozen=True)
class Recipe:
    name: str
    classes: tuple[ClassRule, ...]
    limits: dict[str, Bound]
    segmentation: SegmentParams
    classifier: str = "rules"
    source: Path | None = None
    heads: HeadSettings = HeadSettings()

    @classmethod
    def default_path(cls) -> Path:
        return Path(str(resources.files("stripeline.edge.parts") / "default_recipe.toml"))

    @classmethod
    def default(cls) -> "Recipe":
        return cls.load(cls.default_path())

    @classmethod
    def load(cls, path) -> "Recipe":
        path = Path(path)
        return cls.from_dict(read_toml(path, RecipeError, "recipe file", schema="recipe"), path)

    @classmethod
    def from_dict(cls, data: dict, source: Path | None = None) -> "Recipe":
        where = str(source) if source else "recipe"
        known = {"name", "classifier", "segmentation", "class", "limits", "heads"}
        unknown = set(data) - known
        if unknown:
            raise RecipeError(f"{where}: unknown top-level key(s) {sorted(unknown)}; expected {sorted(known)}")
        classes_raw = data.get("class", [])
        if not isinstance(classes_raw, list) or not classes_raw:
            raise RecipeError(f"{where}: needs at least one [[class]] table")
        classes = []
        for i, entry in enumerate(classes_raw, start=1):
            if not isinstance(entry, dict) or not isinstance(entry.get("name"), str) or not entry["name"]:
                raise RecipeError(f"{where}: class #{i} needs a name = \"...\"")
            name = entry["name"]
            if name == UNKNOWN:
                raise RecipeError(f"{where}: class #{i}: '{UNKNOWN}' is reserved for parts matching no class")
            bounds = {k: _bound(v, f"{where}: class '{name}': {k}") for k, v in entry.items() if k not in ("name", "limits")}
            limits = _bounds_table(entry.get("limits", {}), f"{where}: class '{name}': limits")
            classes.append(ClassRule(name, bounds, limits))
        names = [c.name for c in classes]
        if len(set(names)) != len(names):
            raise RecipeError(f"{where}: class names repeat: {names}")
        seg_raw = data.get("segmentation", {})
        if not isinstance(seg_raw, dict):
            raise RecipeError(f"{where}: [segmentation] must be a table")
        fields = SegmentParams.__dataclass_fields__
        for k, v in seg_raw.items():
            if k not in fields:
                raise RecipeError(f"{where}: [segmentation] has no setting '{k}' (known: {sorted(fields)})")
            if _as_float(v) is None or not 0 <= _as_float(v) <= MAX_SEGMENTATION_MM:
                raise RecipeError(f"{where}: [segmentation] {k} must be a number 0..{MAX_SEGMENTATION_MM:g} "
                                  f"(mm, mm2 for areas), got {v!r:.60}")
        segmentation = SegmentParams(**{k: float(v) for k, v in seg_raw.items()})
        if segmentation.edge_mm > segmentation.threshold_mm:
            raise RecipeError(f"{where}: [segmentation] edge_mm must not exceed threshold_mm")
        classifier = data.get("classifier", "rules")
        if not isinstance(classifier, str) or not (classifier == "rules" or classifier.endswith(".onnx")) \
                or "\0" in classifier:
            raise RecipeError(f"{where}: classifier must be \"rules\" or a path to an .onnx file, got {classifier!r:.80}")
        name = data.get("name", "unnamed")
        if not isinstance(name, str) or not 0 < len(name) <= 256:
            raise RecipeError(f"{where}: name must be text of 1..256 characters, got {name!r:.80}")
        return cls(name, tuple(classes), _bounds_table(data.get("limits", {}), f"{where}: limits"),
                   segmentation, classifier, source, HeadSettings.from_dict(data.get("heads", {}), where))

    def model_path(self) -> Path | None:
        """The ONNX model file for classifier = "<path>", resolved against the recipe's folder."""
        if self.classifier == "rules":
            return None
        base = self.source.parent if self.source else Path.cwd()
        return (base / self.classifier).resolve()

    def failed_limits(self, measurements: dict, class_name: str) -> list[str]:
        """Names of the limits (global, then the class's) that the measurements break."""
        return [f["limit"] for f in self.limit_failures(measurements, class_name)]

    def limit_failures(self, measurements: dict, class_name: str) -> list[dict]:
        """Each broken limit as the part record's `failed_limits` entry: {limit, value, min, max} (a bound the
        recipe does not set is None: JSON has no infinity)."""
        limits = dict(self.limits)
        for rule in self.classes:
            if rule.name == class_name:
                limits.update({f"{k}": v for k, v in rule.limits.items()})
        return [{"limit": k, "value": float(measurements[k]),
                 "min": b.minimum if math.isfinite(b.minimum) else None,
                 "max": b.maximum if math.isfinite(b.maximum) else None}
                for k, b in limits.items() if not b.holds(measurements[k])]


def _as_float(value) -> float | None:
    """A TOML number as a float (an integer too big for one is not a number here), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        return float(value)
    except OverflowError:
        return None


def _bound(value, where: str) -> Bound:
    name = where.rsplit(": ", 1)[-1]
    if name not in MEASUREMENTS:
        raise RecipeError(f"{where}: unknown measurement '{name}' (known: {', '.join(MEASUREMENTS)})")
    if not isinstance(value, dict) or not value or set(value) - {"min", "max"}:
        raise RecipeError(f"{where}: expected {{ min = .., max = .. }} (either or both)")
    for key, v in value.items():
        if _as_float(v) is None or math.isnan(_as_float(v)):
            raise RecipeError(f"{where}: {key} must be a number (inf for no bound), got {v!r:.60}")
    bound = Bound(_as_float(value.get("min", -math.inf)), _as_float(value.get("max", math.inf)))
    if bound.minimum >= bound.maximum:
        raise RecipeError(f"{where}: min {bound.minimum} is not below max {bound.maximum}")
    return bound


def _bounds_table(table, where: str) -> dict[str, Bound]:
    if not isinstance(table, dict):
        raise RecipeError(f"{where}: must be a table of {{ min, max }} bounds")
    return {k: _bound(v, f"{where}: {k}") for k, v in table.items()}

"""Scores of a classifier on parts with known truth: a table by shape, size, height and distance to a class border, against the rules; calibration (ECE); the issue's done-when checks.

Works on plain rows (one per true part), so the edge needs nothing from the simulators: the bench and the
tests build the rows from the envelope generator's truth (sim.training_parts) and the pipeline's parts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..parts.classes import UNKNOWN

# Shapes whose top is a plane: each has a class. Every other shape (dome, sphere cap, two parts touching)
# is unlike every class: the right answer for it is `unknown`.
PLANAR_KINDS = ("cylinder", "box", "wedge")
SIZE_BANDS_MM = ((15.0, 30.0), (30.0, 45.0), (45.0, 60.5))  # largest side of the footprint
HEIGHT_BANDS_MM = ((0.0, 20.0), (20.0, 40.0), (40.0, 60.5))  # highest point of the top
BORDER_BANDS_MM = ((0.0, 0.5), (0.5, 1.5), (1.5, math.inf))  # true top range's distance to a class border
ECE_BINS = 10


@dataclass
class Row:
    """One true part: what it is, and what the model and the rules said of the part the pipeline found there."""

    kind: str
    truth_class: str
    border_mm: float
    size_mm: float
    height_mm: float
    found: bool            # the pipeline found a part within the pairing distance
    model_class: str = ""
    probability: float = float("nan")
    rules_class: str = ""
    source: str = ""
    shiny: bool = False    # a specular part (the pipeline may read its mirror image as surface)

    @property
    def planar(self) -> bool:
        return self.kind in PLANAR_KINDS

    @property
    def expected(self) -> str:
        """The right answer: the true class for a planar top, `unknown` for any other shape."""
        return self.truth_class if self.planar else UNKNOWN

    @property
    def model_right(self) -> bool:
        return self.found and self.model_class == self.expected

    @property
    def rules_right(self) -> bool:
        return self.found and self.rules_class == self.expected


def expected_calibration_error(rows: list[Row], bins: int = ECE_BINS) -> tuple[float, int]:
    """(ECE, parts): over found planar parts, |accuracy - mean probability| per equal-width probability bin,
    weighted by the bin's share. The probability is the model's for the class it named."""
    scored = [r for r in rows if r.found and r.planar and math.isfinite(r.probability)]
    if not scored:
        return float("nan"), 0
    p = np.array([r.probability for r in scored])
    right = np.array([r.model_right for r in scored], dtype=float)
    which = np.minimum((p * bins).astype(int), bins - 1)
    ece = 0.0
    for b in range(bins):
        members = which == b
        if members.any():
            ece += members.mean() * abs(right[members].mean() - p[members].mean())
    return float(ece), len(scored)


def _band(value: float, bands) -> str:
    for lo, hi in bands:
        if lo <= value < hi:
            return f"{lo:g}-{hi:g}" if math.isfinite(hi) else f">={lo:g}"
    return "outside"


def groups(rows: list[Row]) -> list[tuple[str, list[Row]]]:
    """(label, rows) for every line of the table."""
    found = [r for r in rows if r.found]
    out: list[tuple[str, list[Row]]] = [("all parts", found), ("planar tops", [r for r in found if r.planar])]
    for kind in sorted({r.kind for r in found}, key=lambda k: (k not in PLANAR_KINDS, k)):
        out.append((f"shape {kind}", [r for r in found if r.kind == kind]))
    planar = [r for r in found if r.planar]
    for lo, hi in SIZE_BANDS_MM:
        out.append((f"size {_band(lo, SIZE_BANDS_MM)} mm", [r for r in planar if _band(r.size_mm, SIZE_BANDS_MM) == _band(lo, SIZE_BANDS_MM)]))
    for lo, hi in HEIGHT_BANDS_MM:
        out.append((f"height {_band(lo, HEIGHT_BANDS_MM)} mm", [r for r in planar if _band(r.height_mm, HEIGHT_BANDS_MM) == _band(lo, HEIGHT_BANDS_MM)]))
    for lo, hi in BORDER_BANDS_MM:
        out.append((f"border {_band(lo, BORDER_BANDS_MM)} mm", [r for r in planar if _band(r.border_mm, BORDER_BANDS_MM) == _band(lo, BORDER_BANDS_MM)]))
    out.append(("planar shiny", [r for r in planar if r.shiny]))
    out.append(("planar matte", [r for r in planar if not r.shiny]))
    for truth in sorted({r.truth_class for r in planar}):
        out.append((f"class {truth}", [r for r in planar if r.truth_class == truth]))
    return out


def format_table(rows: list[Row], title: str) -> str:
    """The table as the bench prints it (and docs/classifier.md quotes it)."""
    missed = sum(not r.found for r in rows)
    lines = [f"{title}: {len(rows)} true parts, {len(rows) - missed} found by the pipeline ({missed} missed, not scored)",
             f"  {'group':<26}{'parts':>6}{'model right':>13}{'rules right':>13}{'model unknown':>15}"]
    for label, members in groups(rows):
        if not members:
            continue
        n = len(members)
        model = sum(r.model_right for r in members)
        rules = sum(r.rules_right for r in members)
        unknown = sum(r.model_class == UNKNOWN for r in members)
        lines.append(f"  {label:<26}{n:>6}{100 * model / n:>12.1f}%{100 * rules / n:>12.1f}%{unknown:>15}")
    ece, n = expected_calibration_error(rows)
    lines.append(f"  expected calibration error (planar parts, {ECE_BINS} bins): {ece:.3f} over {n} parts")
    return "\n".join(lines)


def done_when(rows: list[Row]) -> dict[str, tuple[bool, str]]:
    """Issue 17's targets on found parts: {check: (met, figures)}."""
    found = [r for r in rows if r.found]
    far = [r for r in found if r.planar and r.border_mm >= 0.5]
    far_wrong = [r for r in far if not r.model_right]
    planar_unknown = [r for r in found if r.planar and r.model_class == UNKNOWN]
    curved = [r for r in found if not r.planar]
    curved_unknown = sum(r.model_class == UNKNOWN for r in curved)
    near = [r for r in found if r.planar and r.border_mm < 0.5]
    near_model, near_rules = sum(r.model_right for r in near), sum(r.rules_right for r in near)
    share = curved_unknown / len(curved) if curved else float("nan")
    return {
        "every planar part >= 0.5 mm from a border named right":
            (not far_wrong, f"{len(far) - len(far_wrong)}/{len(far)}"
             + "".join(f"; wrong: {r.source} ({r.kind}, true {r.truth_class}, {r.border_mm:.2f} mm from a border, "
                       f"model {r.model_class} p={r.probability:.2f})" for r in far_wrong[:5])),
        "no cylinder, box or wedge unknown": (not planar_unknown, f"{len(planar_unknown)} unknown"),
        "unknown on >= 90 % of domes and sphere caps": (bool(curved) and share >= 0.9,
                                                        f"{curved_unknown}/{len(curved)} ({100 * share:.1f} %)"),
        "within 0.5 mm of a border at least as accurate as the rules":
            (near_model >= near_rules, f"model {near_model}/{len(near)}, rules {near_rules}/{len(near)}"),
    }

"""The classifier's features made faster (issue 16) are the same numbers as before: the shipped model was
trained on them. The previous `_robust_plane` is kept here verbatim as the reference; every feature vector
of envelope parts (the independent generator, scanned by the pipeline as replay does) and of hand-made tops
(spikes, a dome, cells on one line) must come out bit for bit the same with either."""

import numpy as np
import pytest

from stripeline.edge.learn import features
from stripeline.sim.training_parts import held_out_seed, scan_scene


def previous_robust_plane(design: np.ndarray, z: np.ndarray, rounds: int = 3):
    """features._robust_plane as it was before issue 16 (commit 207ecc0), unchanged."""
    keep = np.ones(len(z), dtype=bool)
    coef = np.zeros(3)
    sigma = 0.0
    for _ in range(rounds):
        kept = design[keep]
        try:
            coef = np.linalg.solve(kept.T @ kept, kept.T @ z[keep])
        except np.linalg.LinAlgError:
            coef = np.linalg.lstsq(kept, z[keep], rcond=None)[0]
        residual = z - design @ coef
        sigma = float(1.4826 * np.median(np.abs(residual[keep])))
        new_keep = np.abs(residual) <= max(4 * sigma, 1e-6)
        if new_keep.sum() < 6 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return coef, sigma


def both(monkeypatch, record, patch, pitch):
    now = features.part_features(record, patch, pitch)
    with monkeypatch.context() as m:
        m.setattr(features, "_robust_plane", previous_robust_plane)
        before = features.part_features(record, patch, pitch)
    return now, before


@pytest.fixture(scope="module")
def envelope_parts():
    # held-out set A scenes (cached on disk by the classifier's tests, keyed on the pipeline's source)
    return [p for i in range(3) for p in scan_scene(held_out_seed("A", i))]


def test_envelope_parts_give_the_same_feature_vectors_bit_for_bit(envelope_parts, monkeypatch):
    assert len(envelope_parts) >= 4
    for part in envelope_parts:
        now, before = both(monkeypatch, part.record, part.patch, part.pitch_mm)
        assert now.dtype == before.dtype == np.float32
        assert np.array_equal(now, before), (part.truth, now, before)


def _top(kind: str) -> np.ndarray:
    y, x = np.mgrid[0:70, 0:60].astype(np.float64)
    inside = (x - 30) ** 2 + (y - 35) ** 2 < 25 ** 2
    z = {"tilted": 10 + 0.2 * x + 0.05 * y, "dome": 20 - 0.01 * ((x - 30) ** 2 + (y - 35) ** 2)}[kind]
    z = z + np.random.default_rng(1).normal(0, 0.05, z.shape)
    patch = np.where(inside, z, 0.0).astype(np.float32)
    patch[3, :] = np.nan
    return patch


@pytest.mark.parametrize("kind", ["tilted", "dome", "spikes", "one line"])
def test_hand_made_tops_give_the_same_feature_vectors(kind, monkeypatch):
    if kind == "spikes":        # reflections: the robust fit drops them round after round
        patch = _top("tilted")
        patch[30:33, 20:40:3] += 25.0
    elif kind == "one line":    # a one-cell-wide ridge: the plane's normal equations are singular
        patch = np.zeros((40, 40), np.float32)
        patch[20, 5:35] = 8.0
    else:
        patch = _top(kind)
    record = {"max_height_mm": float(np.nanmax(patch)), "mean_height_mm": 10.0, "top_range_mm": 3.0,
              "slope_deg": 5.0, "volume_mm3": 4000.0, "footprint_mm2": 500.0}
    missing = [n for n in features.MEASUREMENT_FEATURES if n not in record]
    record.update({n: 1.0 for n in missing})
    now, before = both(monkeypatch, record, patch, (0.25, 0.3))
    assert np.array_equal(now, before), (now, before)

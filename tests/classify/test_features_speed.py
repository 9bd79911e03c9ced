"""The classifier's features read a bounded sample of the top (issue 16: 2 ms a part): the fits never see more
than features.TOP_SAMPLE_CELLS cells, whatever the footprint or the camera's resolution; what they read on
that sub-grid is what every cell reads (envelope parts: the independent generator, scanned by the pipeline as
replay does), and an analytic top reads the same at every resolution."""

import math

import numpy as np
import pytest

from stripeline.edge.learn import features
from stripeline.sim.training_parts import held_out_seed, scan_scene

PITCHES = (0.42, 0.21, 0.1)  # the demo rig's, the paper rig's and a finer camera's (mm)


def _features(z, pitch):
    seen = np.isfinite(z) & (z > 0.8)
    area = float(seen.sum() * pitch * pitch)
    volume = float(np.nansum(np.where(seen, z, 0)) * pitch * pitch)
    return features.shape_features(z.astype(np.float32), (pitch, pitch), max_height_mm=float(np.nanmax(z)),
                                   volume_mm3=volume, footprint_mm2=area)


def _grid(pitch, size_mm=64.0):
    n = int(size_mm / pitch)
    y, x = np.mgrid[0:n, 0:n]
    return (x - n / 2) * pitch, (y - n / 2) * pitch


def _spy(monkeypatch):
    """The number of cells each robust fit (plane, quadratic) is given."""
    sizes = []
    fit = features._robust_plane

    def counting(design, z, *args, **kwargs):
        sizes.append(len(z))
        return fit(design, z, *args, **kwargs)

    monkeypatch.setattr(features, "_robust_plane", counting)
    return sizes


def test_the_fits_see_a_bounded_sample_and_read_the_same_top_at_every_resolution(monkeypatch):
    rng = np.random.default_rng(16)
    slope = math.tan(math.radians(20))
    tops, domes = [], []
    for pitch in PITCHES:
        x, y = _grid(pitch)
        inside = np.hypot(x, y) < 25
        sizes = _spy(monkeypatch)
        tilted = np.where(inside, 20 + slope * x, 0) + rng.normal(0, 0.05, x.shape)
        tops.append(_features(tilted, pitch))
        assert len(sizes) == 2 and max(sizes) <= features.TOP_SAMPLE_CELLS  # the plane's fit and the quadratic's
        assert inside.sum() > 8 * features.TOP_SAMPLE_CELLS  # (every cell would be many times more)
        sizes.clear()
        sag, radius = 6.0, 25.0
        rho = (radius ** 2 + sag ** 2) / (2 * sag)
        dome = np.where(inside, 20 - rho + sag + np.sqrt(np.maximum(rho ** 2 - x ** 2 - y ** 2, 0)), 0)
        domes.append(_features(dome + rng.normal(0, 0.05, x.shape), pitch))
        assert max(sizes) <= features.TOP_SAMPLE_CELLS
    for pitch, (_, _, rms, _, _, curvature, _, share, on_plane) in zip(PITCHES, tops):
        assert share > 0.95 and curvature < 0.05, pitch
        assert rms == pytest.approx(0.05, abs=0.015), pitch
        # the rim's cell centres lie up to a cell inside the true rim
        assert on_plane == pytest.approx(50 * slope, abs=0.25 + pitch * slope), pitch
    curvatures = [d[5] for d in domes]
    for pitch, dome in zip(PITCHES, domes):
        assert dome[7] < 0.3, pitch  # no plane holds more than a band of the dome
    # the inset top's sag (about 6 mm less the rim's 1.5 mm), the same at every resolution
    assert 3.5 < min(curvatures) and max(curvatures) - min(curvatures) < 0.05 * max(curvatures)


@pytest.fixture(scope="module")
def envelope_parts():
    # held-out set A scenes (cached on disk by the classifier's tests, keyed on the pipeline's source)
    return [p for i in range(3) for p in scan_scene(held_out_seed("A", i))]


def test_the_sub_grid_reads_what_every_cell_reads_on_envelope_parts(envelope_parts, monkeypatch):
    assert len(envelope_parts) >= 4
    names = ("plane_range_mm", "fill_ratio", "top_plane_rms_mm", "rect_fill", "aspect_ratio", "curvature_mm",
             "convexity", "plane_share", "on_plane_range_mm")
    planar = {"plane_range_mm": 0.1, "fill_ratio": 0.01, "top_plane_rms_mm": 0.03, "rect_fill": 1e-6,
              "aspect_ratio": 1e-6, "curvature_mm": 0.08, "convexity": 1e-6, "plane_share": 0.03,
              "on_plane_range_mm": 0.2}
    compared = 0
    for part in envelope_parts:
        sampled = features.part_features(part.record, part.patch, part.pitch_mm)[6:]
        with monkeypatch.context() as m:
            m.setattr(features, "TOP_SAMPLE_CELLS", 10 ** 9)
            m.setattr(features, "FOOTPRINT_SAMPLE_CELLS", 10 ** 9)
            every = features.part_features(part.record, part.patch, part.pitch_mm)[6:]
        if part.truth is None or part.truth["kind"] not in ("cylinder", "box", "wedge"):
            # a dome's band-plane range is not a reading of anything; its share and its sag are
            assert abs(sampled[7] - every[7]) <= 0.04 and sampled[5] == pytest.approx(every[5], rel=0.08, abs=0.08)
            continue
        compared += 1
        for name, s, e in zip(names, sampled, every):
            assert abs(s - e) <= planar[name], (name, s, e, part.truth["kind"])
    assert compared >= 3

"""Colour selection (paper 000, section 4.1 and Table 1): hue statistics, non-overlapping selection, classification."""

import numpy as np
import pytest

from stripeline.edge.oneshot.colours import (ColourError, ColourStats, _max_arcs, merge_stats, paper_table,
                                             rgb_to_hsv, sample_points, select_colours)


def test_largest_disjoint_hue_ranges_on_the_circle():
    # A wraps past 1.0 and so overlaps B; the others are apart: four at most.
    lo = np.array([0.95, 0.00, 0.12, 0.30, 0.50])
    hi = np.array([1.05, 0.10, 0.20, 0.40, 0.90])
    got = _max_arcs(lo, hi, 0.0)
    assert len(got) == 4 and {2, 3, 4} <= set(got) and len({0, 1} & set(got)) == 1
    # With a 0.03 margin B and C (0.02 apart) cannot both stay, A and C (0.07) can.
    got = sorted(_max_arcs(lo, hi, 0.03))
    assert got == [0, 2, 3, 4]
    assert len(_max_arcs(lo, hi, 0.2)) == 2


def test_hue_statistics_are_circular():
    # Reds on both sides of hue 0: the mean must be near 0, not near 0.5.
    samples = np.array([[255, 0, 20], [255, 20, 0], [255, 0, 10], [255, 10, 0]] * 4)
    st = ColourStats.from_samples((255, 0, 0), samples)
    assert abs(((st.hue[1] + 0.5) % 1) - 0.5) < 0.01
    assert st.hue[0] < 0 < st.hue[2] and st.hue[2] - st.hue[0] < 0.05


def test_selection_from_rendered_trials(colours, trial_stats):
    # Six colours, white told apart by saturation, five chromatic ones with disjoint hue ranges.
    assert len(colours) == 6
    assert sum(e.achromatic for e in colours.entries) == 1
    chrom = sorted((e for e in colours.entries if not e.achromatic), key=lambda e: e.hue[1])
    for a, b in zip(chrom, chrom[1:] + chrom[:1]):
        gap = (b.hue[0] - a.hue[2]) % 1.0
        assert 0 < gap < 0.5, (a.name, b.name)
    # Best separated: the smallest gap is far above the noise of a trial's hue (~0.01).
    gaps = [(b.hue[0] - a.hue[2]) % 1.0 for a, b in zip(chrom, chrom[1:] + chrom[:1])]
    assert min(gaps) > 0.08
    # Without a count the paper's rule takes as many as fit: many more than six here.
    assert len(select_colours(merge_stats(trial_stats))) > 12


def test_each_selected_colour_classifies_as_itself(colours, trial_stats):
    by_rgb = {}
    for s in trial_stats:
        by_rgb.setdefault(s.rgb, []).append(s)
    for i, e in enumerate(colours.entries):
        for s in by_rgb[e.rgb]:  # both cameras
            for h in (s.hue[0], s.hue[1], s.hue[2]):
                assert colours.classify_hs(np.array([h % 1.0]), np.array([s.sat[1]]))[0] == i
    # A grey patch is white; a dark-teal hue between two chosen hues, if any, is not a random class.
    assert colours.classify_rgb(np.array([[200, 200, 200]]))[0] == colours.white


def test_paper_table_1_classifies_its_own_colours():
    t = paper_table()
    for i, e in enumerate(t.entries):
        assert t.classify_hs(np.array([e.hue[1]]), np.array([e.sat[1]]))[0] == i
    assert t.names == ["orange", "green", "white", "blue", "magenta", "red"]


def test_sampling_needs_lit_pixels():
    img = np.zeros((20, 20, 3), np.uint8)
    img[5, 5] = 255
    with pytest.raises(ColourError, match="lit pixels"):
        sample_points(img)
    img[:10] = (200, 30, 30)
    pts = sample_points(img)
    assert len(pts) == 15 and np.all(pts[:, 0] == 200)
    assert rgb_to_hsv(pts)[0, 0] == pytest.approx(0.0, abs=1e-6)

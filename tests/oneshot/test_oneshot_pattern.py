"""Stripe patterns: the paper's 66-stripe sequence, De Bruijn sequences and their windows, patterns from images."""

import numpy as np
import pytest

from stripeline.edge.oneshot.colours import ColourError, paper_table
from stripeline.edge.oneshot.pattern import (PAPER_ORDER, Pattern, PatternError, de_bruijn, debruijn_pattern,
                                             from_image, paper_pattern)


def test_paper_pattern_is_66_stripes_in_the_papers_order():
    t = paper_table()
    p = paper_pattern(t)
    assert len(p) == 66 and p.width == 1024 and p.height == 768
    names = [t.names[c] for c in p.colour]
    assert names[:6] == list(PAPER_ORDER) and names[6:12] == list(PAPER_ORDER)
    assert all(names.count(n) == 11 for n in PAPER_ORDER)  # eleven stripes of each colour
    assert np.all(p.x1 - p.x0 == 8) and np.all(np.diff(p.x0) == 15)
    assert p.window is None  # a repeating pattern names no position by itself
    with pytest.raises(PatternError, match="columns"):
        paper_pattern(t, count=66, width=12, gap=6)


@pytest.mark.parametrize("k,n", [(2, 3), (4, 3), (6, 3), (5, 2)])
def test_de_bruijn_has_every_window_once(k, n):
    s = de_bruijn(k, n)
    assert len(s) == k**n
    cyc = s + s[: n - 1]
    windows = {tuple(cyc[i:i + n]) for i in range(len(s))}
    assert len(windows) == k**n


def test_debruijn_pattern_windows_name_positions(colours):
    p = debruijn_pattern(colours, n=3)
    assert p.window == 3 and len(p) == 68  # as many 8+7 px stripes as fit in 1024 columns
    table = p.window_table()
    k = len(colours)
    for i in range(len(p) - 2):
        code = p.colour[i] + k * p.colour[i + 1] + k * k * p.colour[i + 2]
        assert table[code] == i


def test_pattern_survives_json_and_image_round_trips(tmp_path, colours):
    p = debruijn_pattern(colours, n=3)
    f = tmp_path / "p.json"
    p.save(f)
    q = Pattern.load(f)
    assert np.array_equal(q.colour, p.colour) and np.allclose(q.centres, p.centres) and q.window == 3
    r = from_image(p.to_image(), colours)
    assert np.array_equal(r.colour, p.colour) and np.allclose(r.x0, p.x0) and np.allclose(r.x1, p.x1)
    assert r.window == 3  # found from the sequence itself


def test_bad_pattern_images_are_refused(colours):
    img = debruijn_pattern(colours, n=3).to_image().copy()
    img[:100, :200] = 0  # not vertical stripes any more
    with pytest.raises(PatternError, match="differ from the middle row"):
        from_image(img, colours)
    img = debruijn_pattern(colours, n=3).to_image().copy()
    img[:, 100:108] = (128, 64, 0)  # a brown stripe the table does not know
    img[:, 94:100] = 0
    with pytest.raises(ColourError, match="not in the colour table"):
        from_image(img, colours)

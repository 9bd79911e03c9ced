"""The light's proof of air (scan._not_under_light): a sample the sheet passed beneath is dropped, lit terrain never is."""

import numpy as np

from stripeline.edge.laser.scan import _not_under_light

S = -0.84  # the sheet y = Y + S z: light travelling towards +y, as on the envelope's rig


def box_column(step=0.3, y0=20.0, y1=40.0, height=10.0):
    """First hits of sheets with feet Y = 0..60 on a box (front wall facing the light at y0, top at `height`)."""
    ys, zs = [], []
    for foot in np.arange(0.0, 60.0, step):
        at_top = foot + S * height  # the sheet's y at the top's height
        if y0 <= at_top <= y1:
            ys.append(at_top), zs.append(height)  # the top
        elif foot > y0 and at_top < y0:
            ys.append(y0), zs.append((foot - y0) / -S)  # the lit front wall
        elif foot < y0 or at_top > y1:
            ys.append(foot), zs.append(0.0)  # the belt (nothing after the box's shadow until the sheet clears it)
    return np.array(ys), np.array(zs)


def columns(y, z, groups):
    """The same column's samples in several map columns (the proof also looks at a column's neighbours)."""
    return (np.concatenate([np.full(len(y), float(g)) for g in groups]), np.tile(y, len(groups)), np.tile(z, len(groups)))


def test_lit_terrain_is_never_air():
    g, y, z = columns(*box_column(), (-1, 0, 1))
    assert _not_under_light(g, y, z, sheet_s=S, above=0.1, beyond=0.2).all()
    # the mirror image of the rig (sheet leaning the other way, y reversed) keeps everything too
    assert _not_under_light(g, -y, z, sheet_s=-S, above=0.1, beyond=0.2).all()
    # and a mirror point there is air as on the first rig
    g2, y2, z2 = np.append(g, 0.0), np.append(-y, -15.0), np.append(z, 8.0)
    keep = _not_under_light(g2, y2, z2, sheet_s=-S, above=0.1, beyond=0.2)
    assert not keep[-1] and keep[:-1].all()


def test_a_mirror_stripe_in_front_of_a_wall_is_air():
    g, y, z = columns(*box_column(), (-1, 0, 1))
    # a wall reflecting the sheet lands its stripe on the belt in front of it; triangulated on the sheet, the
    # points stand in the air before the wall, where earlier sheets reached the belt beyond them
    mirror_y = np.array([19.0, 17.0, 15.0, 13.0])
    mirror_z = np.array([2.0, 5.0, 8.0, 11.0])
    gg, yy, zz = np.concatenate([g, np.zeros(4)]), np.concatenate([y, mirror_y]), np.concatenate([z, mirror_z])
    keep = _not_under_light(gg, yy, zz, sheet_s=S, above=0.1, beyond=0.2)
    assert keep[: len(y)].all()
    assert not keep[len(y):].any()
    # the light seen in P's column only, not in the columns beside it (a cell next to a side carries the
    # side's height while the light there reached the belt): no proof
    alone = g == 0
    gg, yy, zz = np.concatenate([g[alone], np.zeros(4)]), np.concatenate([y[alone], mirror_y]), np.concatenate([z[alone], mirror_z])
    assert _not_under_light(gg, yy, zz, sheet_s=S, above=0.1, beyond=0.2).all()


def test_the_proof_needs_the_columns_the_fan_could_have_used():
    """A ray from a line generator at finite height crosses P's y in a column nearer the generator: P is air only
    if the light also passed under it in the columns outwards (spread), not just in its own."""
    p = (np.zeros(1), np.array([15.0]), np.array([8.0]))
    near = columns(*box_column(), (-1, 0, 1))
    g, y, z = (np.concatenate([a, b]) for a, b in zip(near, p))
    assert not _not_under_light(g, y, z, sheet_s=S, above=0.1, beyond=0.2)[-1]
    # with a spread of 6 columns the proof is missing outwards
    spread = np.full(len(g), 6.0)
    assert _not_under_light(g, y, z, sheet_s=S, above=0.1, beyond=0.2, spread=spread)[-1]
    # the belt seen in every column out to the spread (and beyond by one): air again
    wide = columns(*box_column(), range(-1, 8))
    g, y, z = (np.concatenate([a, b]) for a, b in zip(wide, p))
    keep = _not_under_light(g, y, z, sheet_s=S, above=0.1, beyond=0.2, spread=np.full(len(g), 6.0))
    assert not keep[-1] and keep[:-1].all()

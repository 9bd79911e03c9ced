"""Partial-sheet rim samples onto their surface: a stripe lit by part of the sheet's thickness, moved along its camera ray.

The triangulator puts every stripe on the sheet's centre plane. Where the sheet straddles a part's rim only the part
of its thickness still on the top lights it (the part behind the centre plane at a trailing rim, ahead of it at a
leading one), so the lit point lies on the top and on the camera's ray through the stripe, but off the centre plane:
it reads high or low, and too far along or short of the rim (issue 10: side stripes 0.5-1.1 mm high). Moving such a
sample along its camera ray onto the surface its column's samples further in define (a least-squares line of those
whose sheets lay wholly on the top) gives it the height and the place where the top was lit. The move is geometry, bounded by what a sheet's thickness can explain, and on the
side of the centre plane the rim leaves lit; a sample the local surface cannot explain so is left as it was.

All functions work on one map column's samples at a time (y along the motion, z up), arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .join import SPLIT_FRACTION


@dataclass(frozen=True)
class Rims:
    """rim_candidates' answer, one entry a sample: the sample (index), its rim's side (-1 trailing, +1 leading),
    whether it is the rim's own (outer) sample, and its surface: the nearer sample (ref) and the line
    z = z0 + slope (y - y0) fitted to it and those beyond (sxx: their spread, sum of (y - y0)^2)."""

    sample: np.ndarray
    ref: np.ndarray
    side: np.ndarray
    outer: np.ndarray
    y0: np.ndarray
    z0: np.ndarray
    slope: np.ndarray
    sxx: np.ndarray


def ray_onto_line(y, z, vy, vz, y1, z1, y2, z2):
    """Where the ray from (y, z) along (vy, vz) meets the line through (y1, z1) and (y2, z2): (y, z, t), t the
    ray's parameter (negative: away from the direction); NaN where the ray runs along the line (no one point)."""
    y, z, vy, vz, y1, z1, y2, z2 = (np.asarray(v, dtype=np.float64) for v in (y, z, vy, vz, y1, z1, y2, z2))
    dy, dz = y2 - y1, z2 - z1
    denom = vy * dz - vz * dy  # cross(v, d)
    scale = np.hypot(vy, vz) * np.hypot(dy, dz)
    with np.errstate(invalid="ignore", divide="ignore"):
        # a ray within ~0.06 deg of the line (or a line of two equal points) meets it nowhere in particular
        t = np.where(np.abs(denom) > 1e-3 * scale, ((y1 - y) * dz - (z1 - z) * dy) / denom, np.nan)
    return y + t * vy, z + t * vz, t


# A rim's partial-sheet samples are looked for at most this many samples in from the step (frames 0.08 mm of
# belt apart, the envelope's densest, and a sheet 1.3 mm thick in travel: 16).
MAX_RUN = 16


# A rim's surface is the least-squares line of this many samples beyond its partial-sheet ones (one column).
N_SURFACE = 4


def _surface_lines(y, z, first, side, noise_z):
    """The least-squares line z = z0 + slope (y - y0) through samples first, first + side, ... (N_SURFACE of them)
    per rim: (y0, z0, slope, sxx, straight), straight where every sample lies within noise_z of it."""
    idx = first[:, None] + side[:, None] * np.arange(N_SURFACE)[None, :]
    ys, zs = y[idx], z[idx]
    y0, z0 = ys.mean(axis=1), zs.mean(axis=1)
    dy = ys - y0[:, None]
    sxx = (dy * dy).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (dy * (zs - z0[:, None])).sum(axis=1) / sxx
        resid = zs - (z0[:, None] + slope[:, None] * dy)
        straight = (np.abs(resid) <= noise_z).all(axis=1) & (sxx > 0)
    return y0, z0, slope, sxx, straight


def shadowed_side(sheet_s: float) -> int:
    """The rim (-1 trailing, +1 leading) whose wall the sheet leaves in shadow: there a partial sheet's stripe is
    the top's alone. The sheet's rays run down along y = Y + sheet_s z, towards +y when it leans back (sheet_s < 0),
    lighting the walls that face -y (leading) and shadowing the trailing ones; the other way round otherwise. At
    the lit wall's rim the stripe takes the wall's light too (a mixed stripe, not a partial sheet's: envelope seed
    12, a leading sample moved onto its top landed 0.25 mm before the rim)."""
    return -1 if sheet_s < 0 else 1


def rim_candidates(g, y, z, joined, *, noise_z: float, sheet_s: float, max_travel_mm: float, sides=(-1, 1)):
    """A column's samples (sorted by y, g its column) that a rim's partial sheet may have lit, each with the
    nearer of the two samples that define its surface: (sample, ref, side, outer), one entry a sample.

    side: -1 at a trailing rim (the top before a step down), +1 at a leading one (after a step up); the surface's
    farther sample is ref + side. The candidates are the rim's last (first) sample on the top, `outer`, and those
    before (after) it whose sheet's centre plane lies within twice `max_travel_mm` (the sheet's half thickness, in
    sheet travel y - sheet_s z) of the outer one's: the outer sample was lit, so the rim lies within a half
    thickness past its plane, and a sheet nearer than a whole thickness may have straddled it too. The surface is
    the first two samples beyond them (their sheets wholly on the top), joined, with a third beyond on their line
    within its noise (a straight surface there, not one noisy or mixed sample); every pair from the rim's sample
    to them is joined (one surface). A step: a neighbour pair of one column not joined
    (joined[k]: samples k and k + 1 are one surface, join.py) whose heights differ by more than three noise steps.
    A sample that two rims would claim (a top one or two samples long) is left out. sides: the rims looked at
    (-1 trailing, +1 leading; see shadowed_side).
    """
    g, y, z = np.asarray(g), np.asarray(y, dtype=np.float64), np.asarray(z, dtype=np.float64)
    joined = np.asarray(joined, dtype=bool)
    n = len(z)
    empty = np.zeros(0, dtype=np.intp)
    if n < 4:
        nothing = np.zeros(0)
        return Rims(empty, empty, empty.astype(np.int8), np.zeros(0, dtype=bool), nothing, nothing, nothing, nothing)
    same = g[1:] == g[:-1]
    step = same & ~joined & (np.abs(np.diff(z)) > 3.0 * noise_z)
    down = np.flatnonzero(step & (z[:-1] > z[1:]))  # k higher, k + 1 beyond the trailing rim
    up = np.flatnonzero(step & (z[1:] > z[:-1])) + 1  # k higher, k - 1 before the leading rim
    down, up = (down if -1 in sides else down[:0]), (up if 1 in sides else up[:0])
    rim = np.concatenate([down, up])
    side = np.concatenate([np.full(len(down), -1), np.full(len(up), 1)]).astype(np.intp)
    travel = y - sheet_s * z
    ref = np.full(len(rim), -1, dtype=np.intp)
    live = np.arange(len(rim))
    for i in range(1, MAX_RUN + 1):
        r = rim[live] + side[live] * i
        # ref and the two beyond it must exist and lie in the rim's column, with every sample between
        inside = (r + 2 * side[live] >= 0) & (r + 2 * side[live] < n)
        live, r = live[inside], r[inside]
        pair = np.minimum(r, r - side[live])  # the pair between r and the sample before it (towards the rim)
        # one surface from the rim's sample in: every pair joined (a chain broken is not one top's)
        live, r = live[same[pair] & joined[pair]], r[same[pair] & joined[pair]]
        if not live.size:
            break
        far_enough = side[live] * (travel[r] - travel[rim[live]]) >= 2.0 * max_travel_mm
        ref[live[far_enough]] = r[far_enough]
        live = live[~far_enough]
    has = ref >= 0
    rim, side, ref = rim[has], side[has], ref[has]
    last = ref + (N_SURFACE - 1) * side
    inside = (last >= 0) & (last < n)
    rim, side, ref = rim[inside], side[inside], ref[inside]
    good = np.ones(len(rim), dtype=bool)
    for i in range(N_SURFACE - 1):  # the surface's samples one surface of the rim's column
        p = np.minimum(ref + i * side, ref + (i + 1) * side)
        good &= same[p] & joined[p]
    rim, side, ref = rim[good], side[good], ref[good]
    y0, z0, slope, sxx, straight = _surface_lines(y, z, ref, side, noise_z)
    rim, side, ref = rim[straight], side[straight], ref[straight]
    y0, z0, slope, sxx = y0[straight], z0[straight], slope[straight], sxx[straight]
    # every sample from the rim to the one before its surface
    count = np.abs(ref - rim)
    entry = np.repeat(np.arange(len(rim)), count)
    offset = np.arange(len(entry)) - np.repeat(np.cumsum(count) - count, count)
    sample = rim[entry] + side[entry] * offset
    uniq, times = np.unique(sample, return_counts=True)
    once = np.isin(sample, uniq[times == 1])
    # a rim whose run another claims is left out whole (its surface is not known)
    whole = np.bincount(entry[~once], minlength=len(rim)) == 0
    keep = whole[entry]
    e = entry[keep]
    return Rims(sample[keep], ref[e], side[e].astype(np.int8), (offset == 0)[keep], y0[e], z0[e], slope[e], sxx[e])


def onto_surface(y, z, vy, vz, rims: Rims, *, sheet_s: float, max_travel_mm: float, noise_z: float):
    """rim_candidates' samples moved along their camera rays onto their surface's line: (y, z, moved), moved per
    entry. vy, vz: each entry's direction towards the camera.

    A sample moves when the lit point so found lies off the sample by more than three times the line's own
    uncertainty there (its samples each within the height noise `noise_z`, carried to the lit point as a least-squares
    line's: noise_z sqrt(1/n + (y - y0)^2 / sxx); within it the sample may well lie on the surface already, and is
    left as it was), within `max_travel_mm` of sheet travel (y - sheet_s z) of the sample's centre plane, on the side
    the rim leaves lit (behind it, smaller travel, at a trailing rim; ahead at a leading one), and with the column's
    order along y kept. Any other is left as it was: the local surface does not explain it (a mixed stripe, a
    surface that bends, another part).
    """
    y, z = np.array(y, dtype=np.float64), np.array(z, dtype=np.float64)
    k, side = np.asarray(rims.sample, dtype=np.intp), np.asarray(rims.side)
    moved = np.zeros(len(k), dtype=bool)
    if not k.size:
        return y, z, moved
    y_new, z_new, _ = ray_onto_line(y[k], z[k], vy, vz, rims.y0, rims.z0, rims.y0 + 1.0, rims.z0 + rims.slope)
    shift = (y_new - y[k]) - sheet_s * (z_new - z[k])  # travel from the centre plane to the lit point
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma = noise_z * np.sqrt(1.0 / N_SURFACE + (y_new - rims.y0) ** 2 / rims.sxx)
        off = np.abs(z_new - z[k]) > 3.0 * sigma
        lit_side = (shift * side > 0) & (np.abs(shift) <= max_travel_mm)
    moved = np.isfinite(y_new) & off & lit_side
    y_try = y.copy()
    y_try[k[moved]] = y_new[moved]
    # the column's order along y kept (a candidate's neighbours are in its column: its run, its surface, the
    # step's other sample): a move that would pass a neighbour is not made (undone until none does)
    for _ in range(len(k)):
        bad = moved & ~((y_try[k - 1] < y_try[k]) & (y_try[k] < y_try[k + 1]))
        if not bad.any():
            break
        moved &= ~bad
        y_try[k[bad]] = y[k[bad]]
    k = k[moved]
    y[k], z[k] = y_new[moved], z_new[moved]
    return y, z, moved


def rejoin_pairs(rims: Rims, moved) -> np.ndarray:
    """The neighbour pairs (index of their first sample) whose join is to be asked again after the moves: each
    moved sample's pairs but a rim's step (which stays a step)."""
    s, d = np.asarray(rims.sample)[moved], np.asarray(rims.side)[moved].astype(np.intp)
    towards_surface = np.minimum(s, s + d)
    towards_rim = np.minimum(s, s - d)[~np.asarray(rims.outer)[moved]]
    return np.union1d(towards_surface, towards_rim)


def rim_splits(split, y, z, y_orig, z_orig, rims: Rims, moved, *, sheet_s: float):
    """The steps beside moved rim samples (split: per neighbour pair, where a step's sides meet, join.step_split)
    placed between the lit point and where its sheet's centre plane meets the surface (y_orig, z_orig: the samples
    as triangulated, on that plane): a copy of split.

    Only part of the sheet reached the top, so the rim lies within the sheet's thickness of the lit point, on the
    side of its centre plane: between the two (at join.SPLIT_FRACTION of the way, as every step's split). The next
    frame's sheet, which bounds a step's higher side otherwise, lies a whole frame further; on a top sloping away
    under a grazing sheet it meets the surface's continuation far past the rim.
    """
    split = np.array(split, dtype=np.float64)
    use = np.asarray(moved) & np.asarray(rims.outer)
    k, d = np.asarray(rims.sample)[use], np.asarray(rims.side)[use]
    if not k.size:
        return split
    y0, z0, m = rims.y0[use], rims.z0[use], rims.slope[use]
    foot = y_orig[k] - sheet_s * z_orig[k]
    # the plane y - sheet_s z = foot meets z = z0 + m (y - y0) at
    with np.errstate(invalid="ignore", divide="ignore"):
        y_c = (foot + sheet_s * (z0 - m * y0)) / (1.0 - sheet_s * m)
    pair = np.where(d < 0, k, k - 1)  # the step's pair: the lower sample beyond the rim
    at = y[k] + SPLIT_FRACTION * (y_c - y[k])
    ok = np.isfinite(at)
    pair, at = pair[ok], at[ok]
    split[pair] = np.clip(at, y[pair], y[pair + 1])
    return split

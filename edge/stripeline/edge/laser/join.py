"""The join/step rule: whether two neighbouring samples lie on one surface, decided from what light and camera could see.

Two samples A, B of one grid line (consecutive along y in a map column, or along x in a profile) span a
chord T. If one surface joined them, that surface was lit by the light sheet and seen by the camera, so
the chord must face both and meet both at an angle: a chord nearly parallel to the sheet is what a
laser shadow leaves (the belt before a wall, then the top after it), one nearly parallel to the camera's
ray is what an occlusion leaves, one along a vertical side is a wall. Those are steps. Everything else is
one surface, however far apart A and B fall: on a top tilted towards the light the stripe sweeps
1/(1 - tan(theta) tan(alpha)) times faster than the belt, so consecutive frames land far apart on it.

In a map column every sample lies on its frame's sheet, y = Y + s*z (Y: where that sheet meets the belt,
s = dy/dz of the sheet), so the chord's angle to the sheet is its sweep: sin(angle) = dY / (|T| sqrt(1 + s^2)),
with dY the sheet's travel between the two frames. `min_incidence_deg` is the most grazing surface a stripe
is still taken from (an angle, not a length: it holds at any belt speed and frame rate).

Across a step, what is unseen is split by what each frame's light proved empty: the sheet that reached the
lower sample passed through air, so the higher surface cannot reach past that sheet at its own height;
the higher side extends half way to that limit and the lower side fills the rest (the lower side is the
conservative guess: nothing is ever drawn higher than what was seen, and a laser shadow is a gap in the
lower surface's light, not in the part).
"""

from __future__ import annotations

import numpy as np

SPLIT_FRACTION = 0.5  # the middle of the interval the rim is known to lie in


def chord_joins(dy, dz, view_y, view_z, *, sheet_s: float, min_incidence_deg: float, noise_z: float,
                faces: bool = True) -> np.ndarray:
    """True where the chord (dy, dz) (dy >= 0) can be one surface lit by the sheet and seen by the camera.

    view_y, view_z: the direction from the chord towards the camera (any length). sheet_s: dy/dz of the
    light sheet (the direction towards the light along it is (s, 1)). noise_z: a height change this small
    is measurement noise and never makes a step. faces: also require the chord to face light and camera
    (in a map column; along a profile the chord runs across the sheet and always faces it).
    """
    dy = np.asarray(dy, dtype=np.float64)
    dz = np.asarray(dz, dtype=np.float64)
    dz_eff = np.sign(dz) * np.maximum(np.abs(dz) - noise_z, 0.0)
    length = np.hypot(dy, dz_eff)
    sin_min = np.sin(np.radians(min_incidence_deg))
    with np.errstate(invalid="ignore", divide="ignore"):
        # to the light: cross(T, (s, 1)) = dy - s dz, which is the sheet's own travel between the samples
        to_light = (dy - sheet_s * dz_eff) / (length * np.hypot(sheet_s, 1.0))
        to_camera = (dy * view_z - dz_eff * view_y) / (length * np.hypot(view_y, view_z))
        if not faces:
            to_light, to_camera = np.abs(to_light), np.abs(to_camera)
        ok = (to_light >= sin_min) & (to_camera >= sin_min)
    return ok | (length <= 1e-9)


def step_split(y_a, z_a, y_b, z_b, *, sheet_s: float, slope_high=0.0, frames_apart=1, sweep=None) -> np.ndarray:
    """Where a step between A (smaller y) and B lies: cells before it take A's side, after it B's.

    The first frame from the higher sample towards the lower one whose light passed through air at the
    higher side's height (`sweep`: where that frame's sheet meets the belt in this line) bounds the higher
    surface (through its sample, with its own side's slope `slope_high`, dz/dy): it ends before that sheet
    meets it. Without `sweep` that is the frame next to the higher sample, the frames between the two
    samples' taken evenly spaced (`frames_apart` > 1: frames between saw nothing in this line). The step is
    half way from the higher sample to that limit (clipped to the gap).
    """
    y_a, z_a, y_b, z_b, m, k = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64)
                                                     for v in (y_a, z_a, y_b, z_b, slope_high, frames_apart)))
    a_high = z_a >= z_b
    y_hi, z_hi = np.where(a_high, y_a, y_b), np.where(a_high, z_a, z_b)
    y_lo, z_lo = np.where(a_high, y_b, y_a), np.where(a_high, z_b, z_a)
    sweep_lo, sweep_hi = y_lo - sheet_s * z_lo, y_hi - sheet_s * z_hi  # where each sample's sheet meets the belt
    if sweep is None:
        sweep = sweep_hi + (sweep_lo - sweep_hi) / np.maximum(k, 1.0)  # the frame next to the higher sample
    else:
        sweep = np.broadcast_to(np.asarray(sweep, dtype=np.float64), y_a.shape)
    # that sheet (y = sweep + s z) meets the plane z = z_hi + m (y - y_hi) at
    den = 1.0 - sheet_s * m
    with np.errstate(invalid="ignore", divide="ignore"):
        limit = (sweep + sheet_s * (z_hi - m * y_hi)) / den
    flat = sweep + sheet_s * z_hi
    limit = np.where(np.isfinite(limit) & (den > 0.05), limit, flat)
    limit = np.clip(limit, y_a, y_b)
    return y_hi + SPLIT_FRACTION * (limit - y_hi)


def interpolate_line(q, key, group, q_group, values, joined, split, *, reach: float, slope_left=None, slope_right=None,
                     base_left=None, base_right=None):
    """Sorted samples (by group, key) -> values at queries q (in q_group), joined pairs blended, steps split.

    joined[i], split[i]: for the pair (sample i, sample i+1) of one group. Across a step a query takes the
    side of `split` it lies on, if the sample on that side is within `reach` along the key (beyond,
    nothing is known: NaN); reach is one number or one per pair. slope_left/right (per pair, d value[0] /
    d key): a step's side continues with its own slope up to the split (NaN or None: level). base_left/right
    (per pair): the height a step's side starts from instead of its sample's (values[0] only). Returns arrays like `values` (NaN where no pair of the group brackets q).
    """
    n = len(key)
    if n < 2:
        return [np.full(len(q), np.nan) for _ in values]
    big = (np.nanmax(np.abs(key)) + np.nanmax(np.abs(q)) + 10.0) * 4.0
    right = np.searchsorted(group * big + key, q_group * big + q)
    left = right - 1
    ok = (left >= 0) & (right < n)
    left_c = np.clip(left, 0, n - 2)
    right_c = left_c + 1
    ok &= (group[left_c] == q_group) & (group[right_c] == q_group)
    k_l, k_r = key[left_c], key[right_c]
    span = k_r - k_l
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(span > 0, (q - k_l) / span, 0.0)
    blend = joined[left_c]
    take_right = q >= split[left_c]
    near = np.where(take_right, k_r - q, q - k_l)
    reach = np.broadcast_to(np.asarray(reach, dtype=np.float64), (n,))[left_c] if np.ndim(reach) else reach
    ok &= blend | (near <= reach)
    out = []
    for index, v in enumerate(values):
        vl, vr = v[left_c], v[right_c]
        if index == 0 and base_left is not None:
            vl = np.asarray(base_left)[left_c]
        if index == 0 and base_right is not None:
            vr = np.asarray(base_right)[left_c]
        if index == 0 and slope_left is not None:
            vl = vl + np.nan_to_num(np.asarray(slope_left)[left_c]) * (q - k_l)
        if index == 0 and slope_right is not None:
            vr = vr + np.nan_to_num(np.asarray(slope_right)[left_c]) * (q - k_r)
        res = np.where(blend, v[left_c] + (v[right_c] - v[left_c]) * frac, np.where(take_right, vr, vl))
        out.append(np.where(ok, res, np.nan))
    return out

"""Decoded edges (camera rows) -> height map on the laser map's grid: fill along rows, then look up each cell.

Two steps, both in numpy/OpenCV:
1. Along each camera row, between neighbouring decoded edges: a linear blend where they are one surface
   (neighbouring projector edges, the usual spacing apart, no steeper than `max_slope`), else a step.  At a
   step each side keeps its height up to the image's own edge found between them (the wall or shadow border,
   an edge the decoder could not name: pixel-exact where the stripes only say "somewhere in this gap"), or
   half way when none was found; a gap wider than a stripe is left unseen.  Result: the map height z of the
   surface seen at every camera pixel (NaN unseen).
2. Each map cell (x, y) looked up in that image where the camera sees the point (x, y, z): z starts at the
   belt and is refined from the image (a fixed point: parallax is small against the head's height).  A cell
   whose look-up does not settle is hidden from the camera (belt behind a part's top edge): unseen.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..laser.scan import HeightMap

# How far a surface reaches past its last stripe edge at a step, in stripe spacings, when no image edge marks
# its border: the border lies 0..1 spacing on; the middle (0.5) over-counts (a border edge the rhythm took as
# the surface's own already moved it on), a quarter under-counts: on rendered boxes and cylinders 0.5 read
# volumes 1.7 % high, 0.25 1 % low (docs/colour.md).
REACH = 0.375


def fill_rows(shape, row, x, z, k, found_row, found_x, *, shadow_dx: int = 0, brightness=None, dark: float = 0.0,
              black=None, max_slope: float = 3.0, max_gap: float = 1.8, x_mm=None, columns=None) -> np.ndarray:
    """Camera-pixel image (h, w) float32 of map z, filled along rows between decoded edges.

    row, x, z, k: decoded edges sorted by (row, x): row, sub-pixel column, map z, projector edge index.
    found_row, found_x: every edge the image showed (decoded or not), sorted by (row, x).
    Towards the projector's shadows (shadow_dx: +1 or -1, the image x direction away from the projector) a
    surface runs on over a stripe only if the stripe is lit (brightness, the image's brightest channel, above
    `dark`) or black in the pattern (`black`: per stripe): a shadow's border is the surface's own end.
    x_mm: map x of each decoded edge (for the slope test); max_gap: a link longer than this many typical
    spacings is a gap; columns: (first, last) image columns wanted (the rest stays NaN).
    """
    h, w = shape
    out = np.full(h * w, np.nan, np.float32)
    n = len(x)
    if n < 2:
        return out.reshape(h, w)
    same = row[1:] == row[:-1]
    gap = x[1:] - x[:-1]
    typical = float(np.median(gap[same])) if same.any() else 1.0
    # The stripes' spacing where each pair lies: that of the single steps beside it (a surface turned from the
    # projector squeezes them), else the image's usual one.
    single = same & (np.abs(k[1:] - k[:-1]) == 1) & (gap < 2.5 * typical)
    g1 = np.where(single, gap, np.nan)
    left, right = np.concatenate([[np.nan], g1[:-1]]), np.concatenate([g1[1:], [np.nan]])
    with np.errstate(invalid="ignore"):
        local = np.where(np.isfinite(left) & np.isfinite(right), 0.5 * (left + right),
                         np.where(np.isfinite(left), left, np.where(np.isfinite(right), right, typical)))
    # each side of a step keeps its own rhythm: the spacing on its own side
    side_a = np.clip(np.where(np.isfinite(left), left, typical), 0.4 * typical, 1.6 * typical)
    side_b = np.clip(np.where(np.isfinite(right), right, typical), 0.4 * typical, 1.6 * typical)
    typical = np.clip(local, 0.4 * typical, 1.6 * typical)
    dz = z[1:] - z[:-1]
    dxm = np.abs(x_mm[1:] - x_mm[:-1]) if x_mm is not None else gap
    joined = same & (np.abs(k[1:] - k[:-1]) == 1) & (gap < max_gap * typical) & \
        (np.abs(dz) <= max_slope * np.maximum(dxm, 1e-6) + 0.3)
    # Edges found between two decoded ones but not named (their window crossed a step, a chain of rows mixed
    # two edges): if as many lie between as the projector edges skipped, evenly spaced, one surface still.
    skipped = np.abs(k[1:] - k[:-1])
    # The image edges found between each pair of decoded neighbours: ia .. ib.
    key_f = found_row.astype(np.float64) * (w + 8) + found_x
    key_a = row[:-1].astype(np.float64) * (w + 8) + x[:-1]
    key_b = row[1:].astype(np.float64) * (w + 8) + x[1:]
    ia = np.searchsorted(key_f, key_a + 0.5)  # first found edge beyond the left sample (not itself)
    ib = np.searchsorted(key_f, key_b - 0.5) - 1  # last found edge before the right sample
    has = (ia <= ib) & (ia < len(key_f)) & (ib >= 0)
    between = np.where(has, ib - ia + 1, 0)
    bridged = same & (skipped >= 2) & (between == skipped - 1) & (np.abs(gap - skipped * typical) < 0.3 * skipped * typical) \
        & (np.abs(dz) <= max_slope * np.maximum(dxm, 1e-6) + 0.3)
    joined |= bridged
    step = same & ~joined
    fx = found_x.astype(np.float64)
    nf = len(fx)
    # At a step each side runs on over the image edges that keep its stripes' rhythm (edges the decoder found
    # but could not name), the higher side first: the lower one is what the top hides or shadows there.
    ext_a, ext_b = x[:-1].astype(np.float64), x[1:].astype(np.float64)
    ja, jb = ia.copy(), ib.copy()
    go_a, go_b = same.copy(), same.copy()
    steps = np.sign(k[1:] - k[:-1])[single]
    direction = int(np.sign(np.median(steps))) if len(steps) else 1  # projector edges' order along a row
    ka, kb = k[:-1].astype(np.int64), k[1:].astype(np.int64)
    check_a, check_b = shadow_dx > 0, shadow_dx < 0  # a runs to +x, b to -x
    if brightness is None or black is None:
        check_a = check_b = False
    else:
        black = np.asarray(black, bool)

    def lit(r, x0, x1, edge_from, edge_to):
        """The stripe between two edges (image x0..x1 on row r) is lit, or the pattern's is black there."""
        mid = np.clip(np.rint(0.5 * (x0 + x1)).astype(np.int64), 0, w - 1)
        stripe = np.maximum(edge_from, edge_to)  # edge j lies between stripes j and j + 1
        dark_pattern = black[np.clip(stripe, 0, len(black) - 1)]
        return (brightness[np.clip(r, 0, h - 1), mid] > dark) | dark_pattern

    for m in range(1, 9):
        ca = fx[np.clip(ja, 0, nf - 1)]
        ok = go_a & has & (ja <= ib) & (np.abs(ca - ext_a - side_a) < 0.3 * side_a)
        if check_a:
            ok &= lit(row[:-1], ext_a, ca, ka + (m - 1) * direction, ka + m * direction)
        ext_a, ja, go_a = np.where(ok, ca, ext_a), ja + ok, ok
        cb = fx[np.clip(jb, 0, nf - 1)]
        ok = go_b & has & (jb >= ia) & (np.abs(ext_b - cb - side_b) < 0.3 * side_b)
        if check_b:
            ok &= lit(row[1:], cb, ext_b, kb - (m - 1) * direction, kb - m * direction)
        ext_b, jb, go_b = np.where(ok, cb, ext_b), jb - ok, ok
        if not (go_a.any() or go_b.any()):
            break
    # beyond its last edge a surface reaches on by up to a spacing (REACH of it), or to the next edge found
    next_a = np.where(ja <= ib, fx[np.clip(ja, 0, nf - 1)], x[1:])
    prev_b = np.where(jb >= ia, fx[np.clip(jb, 0, nf - 1)], x[:-1])
    reach_a = np.minimum(ext_a + REACH * side_a, next_a)
    reach_b = np.maximum(ext_b - REACH * side_b, prev_b)
    a_high = z[:-1] >= z[1:]
    split_a = np.where(a_high, reach_a, np.minimum(reach_a, reach_b))
    split_b = np.where(a_high, np.maximum(reach_b, reach_a), reach_b)
    use = joined | step
    if columns is not None:
        use &= (x[1:] >= columns[0]) & (x[:-1] <= columns[1])
    i = np.flatnonzero(use)
    lo = np.ceil(x[i]).astype(np.int64)
    hi = np.ceil(x[i + 1]).astype(np.int64)  # pixels lo .. hi-1 lie in [x_i, x_i+1)
    if columns is not None:
        lo, hi = np.maximum(lo, int(columns[0])), np.minimum(hi, int(columns[1]) + 1)
    length = np.maximum(hi - lo, 0)
    total = int(length.sum())
    if total == 0:
        return out.reshape(h, w)
    pair = np.repeat(np.arange(len(i)), length)
    start = np.repeat(np.cumsum(length) - length, length)
    j = lo[pair] + (np.arange(total) - start)
    ii = i[pair]
    xa, xb = x[ii], x[ii + 1]
    za, zb = z[ii], z[ii + 1]
    f = (j - xa) / np.maximum(xb - xa, 1e-9)
    lin = za + f * (zb - za)
    held = np.where(j <= split_a[ii], za, np.where(j >= split_b[ii], zb, np.nan))
    val = np.where(joined[ii], lin, held)
    ok = (j >= 0) & (j < w)
    out[row[ii][ok].astype(np.int64) * w + j[ok]] = val[ok]
    return out.reshape(h, w)


class MapLookup:
    """Map cells -> camera pixels through the camera's lens: X_cam = R^T (X_map - t), then the Brown model."""

    def __init__(self, K: np.ndarray, dist: np.ndarray, R_map: np.ndarray, t_map: np.ndarray):
        self.K = np.asarray(K, np.float64)
        k = np.zeros(5)
        d = np.asarray(dist, np.float64).ravel()
        k[:min(5, len(d))] = d[:5]
        self.dist = k
        self.Rt = np.asarray(R_map, np.float64).T  # map -> camera rotation
        self.t = np.asarray(t_map, np.float64)

    def pixels(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray):
        """Camera pixel (u, v) float32 of map points; NaN behind the camera."""
        R = self.Rt
        dx, dy, dz = X - self.t[0], Y - self.t[1], Z - self.t[2]
        cx = R[0, 0] * dx + R[0, 1] * dy + R[0, 2] * dz
        cy = R[1, 0] * dx + R[1, 1] * dy + R[1, 2] * dz
        cz = R[2, 0] * dx + R[2, 1] * dy + R[2, 2] * dz
        with np.errstate(divide="ignore", invalid="ignore"):
            xn, yn = cx / cz, cy / cz
        k1, k2, p1, p2, k3 = self.dist
        r2 = xn * xn + yn * yn
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        K = self.K
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        bad = ~(cz > 1.0)
        u[bad] = -1e4
        v[bad] = -1e4
        return u.astype(np.float32), v.astype(np.float32)


def sample(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear where all four neighbours are seen, else the nearest pixel's value (NaN unseen or outside)."""
    lin = cv2.remap(image, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    near = cv2.remap(image, u, v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return np.where(np.isfinite(lin), lin, near)


def rasterise(zimage: np.ndarray, lookup: MapLookup, xs: np.ndarray, ys: np.ndarray, *, iterations: int = 3,
              settle_mm: float = 0.3, row_step: int = 1) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Heights (len(ys), len(xs)) float32 on the map grid from the camera-pixel height image, and each cell's
    camera pixel (u, v) at its height.  row_step: zimage holds every row_step-th camera row only."""
    X, Y = np.meshgrid(np.asarray(xs, np.float32), np.asarray(ys, np.float32))
    R, t = lookup.Rt, lookup.t.astype(np.float32)
    # X_cam = R^T (X_map - t) is A + z b with A the cell at the belt: only z changes between iterations.
    dx, dy = X - t[0], Y - t[1]
    A = [np.float32(R[i, 0]) * dx + np.float32(R[i, 1]) * dy - np.float32(R[i, 2] * t[2]) for i in range(3)]
    b = [np.float32(R[i, 2]) for i in range(3)]
    K = lookup.K.astype(np.float32)
    k1, k2, p1, p2, k3 = (np.float32(v) for v in lookup.dist)
    z = np.zeros(X.shape, np.float32)
    prev = z
    u = v = None
    for _ in range(iterations):
        zz = np.nan_to_num(z, nan=0.0)
        cz = A[2] + zz * b[2]
        xn = (A[0] + zz * b[0]) / cz
        yn = (A[1] + zz * b[1]) / cz
        r2 = xn * xn + yn * yn
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xy2 = 2 * xn * yn
        xd = xn * radial + p1 * xy2 + p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2 * yn * yn) + p2 * xy2
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        prev, z = z, sample(zimage, u, v if row_step == 1 else v / np.float32(row_step))
    # A cell whose look-up still moves sees something else from where it would stand: hidden, unseen.
    with np.errstate(invalid="ignore"):
        unsettled = (np.abs(z - prev) > settle_mm) | (np.isnan(z) != np.isnan(prev))
    z[unsettled] = np.nan
    return z, (u, v)


def grid(lo: float, hi: float, pitch: float, limits: tuple | None = None) -> np.ndarray:
    """Cell centres k * pitch covering [lo, hi] (the laser map's convention: multiples of the pitch), within limits."""
    if limits is not None:
        lo, hi = max(lo, limits[0]), min(hi, limits[1])
    a = int(np.floor(lo / pitch))
    b = int(np.floor(hi / pitch))
    return pitch * np.arange(a, max(b, a) + 1, dtype=np.float64)


def heightmap(z: np.ndarray, xs: np.ndarray, ys: np.ndarray, pitch: float) -> HeightMap:
    return HeightMap(z.astype(np.float32), float(xs[0]), float(ys[0]), (float(pitch), float(pitch)))

"""One camera and a projector with a standard procam calibration: decode the pattern, triangulate column planes.

Two codes: colour-coded De Bruijn stripes (decoded by the two-camera path's decoder and window votes) and
transition-coded stripes (each edge's colour change a symbol).  Decoded features are met with the
projector column they came from: the column's plane through the projector centre (tangent to the column's
surface under the lens distortion at the point's projector row), refined by Newton steps along the camera
ray until the point projects, through the distortion model, onto that column.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import StripelineError
from .decode import decode, link_runs
from .match import debruijn_votes
from .pattern import Pattern
from .procam import ProcamCalibration
from .transitions import NO_CHANGE, TransitionPattern, signed_code

UNDISTORT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


class SingleError(StripelineError):
    """The images do not fit the calibration or the pattern; the message says what to fix."""


# ---- photometric normalisation --------------------------------------------------------------------------------

def normalise(image: np.ndarray, white: np.ndarray | None = None, off: np.ndarray | None = None,
              min_white: float = 12.0, min_share: float = 0.12) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel, per-channel (image - off) / (white - off) as float32, and where that is defined.

    With no white frame the image is returned as float (0..1) and every pixel valid: the decoders then
    normalise locally.  Pixels whose white frame is within `min_white` counts of the off frame (shadow,
    black surface, outside the projector), or where one channel is far weaker than the others, are not valid.
    """
    img = image.astype(np.float32)
    if white is None:
        return img / 255.0, np.ones(image.shape[:2], bool)
    if white.shape != image.shape or (off is not None and off.shape != image.shape):
        raise SingleError(f"white/off frames must have the image's shape {image.shape}")
    base = off.astype(np.float32) if off is not None else np.zeros_like(img)
    span = white.astype(np.float32) - base
    # Each channel divided by its own span: the surface's colour cancels.  A channel the surface hardly
    # reflects (under `min_share` of its brightest channel, or under `min_white` counts) cannot show its
    # flips: such pixels are not valid (their edges are dropped, not guessed).
    valid = span.min(axis=2) >= np.maximum(min_white, min_share * span.max(axis=2))
    span = np.maximum(span, min_white)
    return (img - base) / span, valid


def _linear(image: np.ndarray, gamma: float) -> np.ndarray:
    """Undo a camera's gamma (encoded value = linear ** (1/gamma)) on a uint8 image, as uint8."""
    if gamma == 1.0:
        return image
    lut = np.clip(np.rint(255.0 * (np.arange(256) / 255.0) ** gamma), 0, 255).astype(np.uint8)
    return cv2.LUT(image, lut)


# ---- transition-coded edges ----------------------------------------------------------------------------------

@dataclass
class Edges:
    """Edges found in one image: position (OpenCV pixels), symbol, its confidence, and what they decoded to."""

    row: np.ndarray
    x: np.ndarray  # sub-pixel column, OpenCV convention (pixel centres at integers)
    code: np.ndarray  # signed code 0..26 (NO_CHANGE where unreadable)
    conf: np.ndarray  # 0..1: how far each channel's change is from the decision threshold
    index: np.ndarray = None  # projector edge, -1 where not decoded
    confidence: np.ndarray = None  # of the decode (segment vote share x symbol confidence)
    segment: np.ndarray = None


def find_edges(norm: np.ndarray, valid: np.ndarray, *, local: bool, window: int = 15, threshold: float = 0.5,
               min_strength: float = 0.35, min_contrast: float = 0.05) -> Edges:
    """Colour edges along every row: local maxima of the summed per-channel change, each channel's sign.

    `local`: scale each channel by its local range along the row (no white frame); otherwise the
    normalised image is used as is (a flip is about 1).
    """
    w = norm.shape[1]
    g = norm[:, 1:] - norm[:, :-1]  # (h, w-1, 3): change between pixel j and j+1, located at j + 0.5
    r = None
    if local:
        # Each channel's changes relative to its local range along the row.  The range is smoothed and
        # divides the differences (not the image), so its steps where the window passes an edge make no
        # false edges.  A channel that does not flip in the window has only noise as its range: floor it
        # at a share of the strongest channel's range, and at an absolute contrast.
        k = np.ones((1, window), np.uint8)
        rng = cv2.dilate(norm, k) - cv2.erode(norm, k)
        rng = cv2.blur(rng, (window, 1))
        # reductions over the three channels written out: numpy's over a last axis of three are several
        # times slower than these (the colour head's time budget runs this per shot)
        top = np.maximum(np.maximum(rng[..., 0], rng[..., 1]), rng[..., 2])[..., None]
        rng = np.maximum(rng, np.maximum(0.25 * top, min_contrast))
        r = 0.5 * (rng[:, 1:] + rng[:, :-1])
        g = g / r
    a = np.abs(g)
    s = a[..., 0] + a[..., 1] + a[..., 2]
    peak = np.zeros_like(s, bool)
    peak[:, 1:-1] = (s[:, 1:-1] > s[:, :-2]) & (s[:, 1:-1] >= s[:, 2:]) & (s[:, 1:-1] >= min_strength)
    ok = valid[:, 1:] & valid[:, :-1]
    peak &= ok
    rows, cols = np.nonzero(peak)
    sl, sc, sr = s[rows, cols - 1], s[rows, cols], s[rows, cols + 1]
    # Sub-pixel: a Gaussian through the three samples (the blurred edge's change profile is close to one;
    # a parabola locks onto pixel positions by up to 0.2 px).
    ll, lc, lr = (np.log(np.maximum(v, 1e-6)) for v in (sl, sc, sr))
    den = ll - 2 * lc + lr
    off = np.where(den < 0, 0.5 * (ll - lr) / np.where(den < 0, den, -1), 0.0)
    x = cols + 0.5 + np.clip(off, -0.5, 0.5)
    # The plateau difference across the edge (pixels j-1 and j+2; edges are blurred over ~2 px) is the
    # symbol's evidence; taken only where there are edges, 0 at the row's ends.
    inner = (cols >= 1) & (cols <= w - 3)
    cl, cr = np.clip(cols - 1, 0, None), np.minimum(cols + 2, w - 1)
    d = norm[rows, cr] - norm[rows, cl]
    if r is not None:
        d = d / r[rows, cols]
    d = np.where(inner[:, None], d, 0.0)
    ratio = np.abs(d)
    sign = np.where(ratio > threshold, np.sign(d), 0).astype(int)
    # Confidence: the least clear channel's distance from the threshold, 1 = a full flip or none at all.
    conf = np.clip(np.abs(ratio - threshold) / threshold, 0, 1).min(axis=1)
    code = signed_code(sign)
    code = np.where(conf >= 0.15, code, NO_CHANGE)
    return Edges(rows, x, code, conf)


def decode_edges(edges: Edges, pattern: TransitionPattern, shape, *, min_rows: int = 6, min_share: float = 0.7,
                 max_gap_factor: float = 1.8) -> Edges:
    """Windows of n neighbouring edges along each row name their projector edges; chains of rows vote.

    An edge is decoded when the chain it belongs to (the same symbol, row after row, within 1.5 px) names
    one projector edge in at least `min_share` of its window readings; other edges stay -1.
    """
    h, w = shape
    n = pattern.window
    N = len(edges.x)
    idx = np.full(N, -1)
    edges.index, edges.confidence, edges.segment = idx, np.zeros(N), np.full(N, -1)
    if N < n:
        return edges
    table = pattern.window_lookup()
    gaps = np.diff(edges.x)
    same = np.diff(edges.row) == 0
    typical = np.median(gaps[same]) if same.any() else 1.0
    link = same & (gaps < max_gap_factor * typical)
    if len(gaps) > 2:  # a link much wider than its neighbours hides a lost edge
        prev = np.concatenate([[np.inf], gaps[:-1]])
        nxt = np.concatenate([gaps[1:], [np.inf]])
        local = np.minimum(np.where(np.concatenate([[False], same[:-1]]), prev, np.inf),
                           np.where(np.concatenate([same[1:], [False]]), nxt, np.inf))
        link &= gaps < 1.6 * np.minimum(local, max_gap_factor * typical)
    start = np.arange(N - n + 1)
    ok = np.ones(len(start), bool)
    code = np.zeros(len(start), np.int64)
    for m in range(n):
        c = edges.code[start + m]
        ok &= c != NO_CHANGE
        code += c.astype(np.int64) * 27 ** m
        if m < n - 1:
            ok &= link[start + m]
    pos = np.where(ok, table[np.where(ok, code, 0)], -1)
    good = pos >= 0
    # Each edge's readings: from each window holding it.
    reads_e = np.concatenate([start[good] + m for m in range(n)])
    reads_j = np.concatenate([pos[good] + m for m in range(n)])
    # Chains over rows: the two-camera decoder's linker, with the symbol as the 'colour'.
    cls = np.where(edges.code != NO_CHANGE, edges.code, -1)
    xi = np.floor(edges.x).astype(int)
    seg, _, seg_len, _ = link_runs(edges.row, xi - 1, xi + 2, edges.x + 0.5, cls, h, w + 1, min_rows)
    edges.segment = seg
    S = len(seg_len)
    if S == 0 or len(reads_e) == 0:
        return edges
    J = len(pattern)
    rs = seg[reads_e]
    keep = rs >= 0
    cnt = np.bincount(rs[keep] * J + reads_j[keep], minlength=S * J).reshape(S, J)
    total = cnt.sum(axis=1)
    best = cnt.argmax(axis=1)
    share = np.where(total > 0, cnt[np.arange(S), best] / np.maximum(total, 1), 0)
    accept = (total >= 3) & (share >= min_share)
    # The symbol must be the pattern's at that edge (windows could outvote a chain of another symbol).
    codes = pattern.codes()
    seg_code = np.full(S, -1)
    in_seg = seg >= 0
    seg_code[seg[in_seg]] = edges.code[in_seg]
    accept &= codes[best] == seg_code
    e_ok = in_seg & accept[np.maximum(seg, 0)]
    idx[e_ok] = best[seg[e_ok]]
    e_ok &= fits_neighbours(idx, seg, link, S)
    idx[:] = -1
    idx[e_ok] = best[seg[e_ok]]
    edges.index = idx
    edges.confidence = np.where(e_ok, share[np.maximum(seg, 0)] * edges.conf, 0.0)
    return edges


def fits_neighbours(idx: np.ndarray, seg: np.ndarray, link: np.ndarray, S: int, min_share: float = 0.5) -> np.ndarray:
    """Per feature (in row order): whether its chain fits its row neighbours.

    Most of a chain's features must have a decoded neighbour in the row one pattern position away on
    the right side.  A false feature (a silhouette, a shadow's border, a misread colour) that happened
    to win its chain's vote has neighbours of other surfaces or positions, far off in the pattern.
    `link[i]` says features i and i+1 are neighbours (same row, regular spacing).
    """
    ok = idx >= 0
    nb_l = np.concatenate([[False], link]) & (np.concatenate([[-9], idx[:-1]]) == idx - 1)
    nb_r = np.concatenate([link, [False]]) & (np.concatenate([idx[1:], [-9]]) == idx + 1)
    fits = ok & (nb_l | nb_r)
    s = np.where(ok, seg, 0)
    share = np.bincount(s[ok], weights=fits[ok], minlength=S) / np.maximum(np.bincount(s[ok], minlength=S), 1)
    # And each feature on its own: one whose decoded neighbours all disagree is where a chain ran on into
    # another stripe (two of one colour or symbol meeting); with no decoded neighbour it cannot be judged.
    has_l = np.concatenate([[False], link]) & (np.concatenate([[-9], idx[:-1]]) >= 0)
    has_r = np.concatenate([link, [False]]) & (np.concatenate([idx[1:], [-9]]) >= 0)
    return ok & (share[s] >= min_share) & (fits | ~(has_l | has_r))


def row_links(row: np.ndarray, x: np.ndarray, max_gap_factor: float = 1.8) -> np.ndarray:
    """link[i]: features i and i+1 (row-major order) are neighbours: same row, no wider than usual apart."""
    gaps = np.diff(x)
    same = np.diff(row) == 0
    typical = np.median(gaps[same]) if same.any() else 1.0
    return same & (gaps > 0) & (gaps < max_gap_factor * typical)


# ---- triangulation: camera rays met with projector column surfaces -----------------------------------------------

def transform(points: np.ndarray, R: np.ndarray, t=None) -> np.ndarray:
    """points @ R.T + t for (N, 3) points, written column by column: a matrix product of (N, 3) by (3, 3) goes
    to OpenBLAS, which runs it on every core and spins its threads after (twice the CPU time on two cores;
    the colour head's budget is one core)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    R = np.asarray(R, np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    out = np.empty_like(p)
    for i in range(3):
        out[:, i] = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + (0.0 if t is None else float(t[i]))
    return out


class ColumnPlanes:
    """Intersections of camera rays with the surfaces of projector columns, through both lens models."""

    def __init__(self, cal: ProcamCalibration):
        self.cal = cal
        self.rvec = cv2.Rodrigues(cal.R)[0]
        self.centre = cal.projector_centre

    def rays(self, xy: np.ndarray) -> np.ndarray:
        c = self.cal.camera
        und = cv2.undistortPointsIter(np.asarray(xy, np.float64).reshape(-1, 1, 2), c.K, c.dist, None, None,
                                      UNDISTORT).reshape(-1, 2)
        return np.column_stack([und, np.ones(len(und))])  # z = 1: t is the depth

    def project(self, pts: np.ndarray) -> np.ndarray:
        """Projector pixels of camera-frame points: OpenCV's model (radial k1..k6, tangential p1, p2) in numpy,
        several times faster than cv2.projectPoints for many points; 12 or 14 terms go to OpenCV."""
        p = self.cal.projector
        if len(p.dist) > 8:
            uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), self.rvec, self.cal.T, p.K, p.dist)
            return uv.reshape(-1, 2)
        k = np.zeros(8)
        k[:len(p.dist)] = p.dist
        k1, k2, p1, p2, k3, k4, k5, k6 = k
        q = transform(pts, self.cal.R, self.cal.T)
        x, y = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        K = p.K
        return np.column_stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]])

    def _proj_rays(self, uv):
        p = self.cal.projector
        und = cv2.undistortPointsIter(np.asarray(uv, np.float64).reshape(-1, 1, 2), p.K, p.dist, None, None,
                                      UNDISTORT).reshape(-1, 2)
        return np.column_stack([und, np.ones(len(und))])

    def triangulate(self, xy: np.ndarray, u: np.ndarray, *, newton: int = 2):
        """Camera-frame points (N, 3) mm where camera pixels xy meet projector columns u; and |u residual| px."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        u = np.asarray(u, float).ravel()
        if len(xy) == 0:
            return np.zeros((0, 3)), np.zeros(0)
        d = self.rays(xy)
        R, C = self.cal.R, self.centre
        v = np.full(len(u), self.cal.projector.K[1, 2])
        t = np.full(len(u), np.nan)
        for _ in range(3):  # the column's tangent plane at the point's projector row, then that row again
            a = self._proj_rays(np.column_stack([u, v - 15]))
            b = self._proj_rays(np.column_stack([u, v + 15]))
            nrm = np.cross(a, b) @ R  # plane normal in camera coordinates (R^T n)
            den = np.einsum("ij,ij->i", nrm, d)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(np.abs(den) > 1e-9, (nrm @ C) / den, np.nan)
            pts = t[:, None] * d
            good = np.isfinite(t) & (t > 0)
            uv = np.full((len(u), 2), np.nan)
            if good.any():
                uv[good] = self.project(pts[good])
            v = np.where(np.isfinite(uv[:, 1]), uv[:, 1], v)
        return self.onto_columns(t, d, u, newton=newton)

    def onto_columns(self, t: np.ndarray, d: np.ndarray, u: np.ndarray, *, newton: int):
        """Newton steps of depths t along rays d onto projector columns u, exactly as the distortion model has
        them: the points (N, 3) and |u residual| px (inf where a ray has no depth in front)."""
        for _ in range(newton):
            good = np.isfinite(t) & (t > 0)
            if not good.any():
                break
            dt = 1e-3 * t[good]
            u0 = self.project(t[good, None] * d[good])[:, 0]
            u1 = self.project((t[good] + dt)[:, None] * d[good])[:, 0]
            slope = (u1 - u0) / dt
            with np.errstate(divide="ignore", invalid="ignore"):
                step = np.where(np.abs(slope) > 1e-9, (u[good] - u0) / slope, np.nan)
            t[good] = t[good] + step
        pts = t[:, None] * d
        res = np.full(len(u), np.inf)
        good = np.isfinite(t) & (t > 0)
        if good.any():
            res[good] = np.abs(self.project(pts[good])[:, 0] - u[good])
        return pts, res


# ---- the pipeline -----------------------------------------------------------------------------------------------

@dataclass
class SingleCloud:
    points: np.ndarray  # (N, 3) camera frame, mm
    colour: np.ndarray  # (N, 3) uint8
    feature: np.ndarray  # (N,) projector edge or stripe index
    confidence: np.ndarray  # (N,)
    pixel: np.ndarray  # (N, 2) OpenCV pixel position
    report: dict = field(default_factory=dict)
    edges: object = None


class SingleReconstructor:
    """Decode one camera image of a transition or colour-stripe pattern and triangulate with a procam calibration."""

    def __init__(self, cal: ProcamCalibration, pattern, *, camera_gamma: float = 1.0,
                 depth_range: tuple = (50.0, 5000.0), max_residual: float = 0.05, min_confidence: float = 0.0):
        if not isinstance(pattern, (Pattern, TransitionPattern)):
            raise SingleError("pattern must be a colour-stripe Pattern or a TransitionPattern")
        if isinstance(pattern, Pattern) and not pattern.window:
            raise SingleError("a repeating colour pattern names no position: one camera needs a coded pattern "
                              "(De Bruijn over colours, or transition-coded)")
        pw, ph = cal.projector.size
        if (pattern.width, pattern.height) != (pw, ph):
            raise SingleError(f"the pattern is {pattern.width}x{pattern.height} px, the calibration's projector "
                              f"{pw}x{ph}: use the image that was projected")
        self.cal, self.pattern, self.gamma = cal, pattern, camera_gamma
        self.depth_range, self.max_residual, self.min_confidence = depth_range, max_residual, min_confidence
        self.planes = ColumnPlanes(cal)

    def _check(self, image, what):
        w, h = self.cal.camera.size
        if image is None:
            return None
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise SingleError(f"{what}: need an 8-bit RGB image")
        if image.shape[:2] != (h, w):
            raise SingleError(f"{what} is {image.shape[1]}x{image.shape[0]} px, the calibrated camera {w}x{h}")
        return _linear(image, self.gamma)

    def run(self, image: np.ndarray, white: np.ndarray | None = None, off: np.ndarray | None = None) -> SingleCloud:
        t0 = time.perf_counter()
        img = self._check(image, "camera image")
        white, off = self._check(white, "white frame"), self._check(off, "off frame")
        if isinstance(self.pattern, TransitionPattern):
            xy, u, feat, conf, found, extra = self._transitions(img, white, off)
        else:
            xy, u, feat, conf, found, extra = self._stripes(img, white, off)
        t1 = time.perf_counter()
        pts, res = self.planes.triangulate(xy, u)
        z = pts[:, 2] if len(pts) else np.zeros(0)
        ok = (res <= self.max_residual) & (z >= self.depth_range[0]) & (z <= self.depth_range[1]) & \
             (conf >= self.min_confidence)
        t2 = time.perf_counter()
        xi = np.clip(np.rint(xy[:, 0]).astype(int), 0, image.shape[1] - 1) if len(xy) else np.zeros(0, int)
        yi = np.clip(np.rint(xy[:, 1]).astype(int), 0, image.shape[0] - 1) if len(xy) else np.zeros(0, int)
        colour = image[yi, xi] if len(xy) else np.zeros((0, 3), np.uint8)
        report = {"pattern": self.pattern.kind, "points": int(ok.sum()), "features_found": int(found),
                  "features_decoded": int(len(u)), "decoded_share": round(len(u) / found, 4) if found else 0.0,
                  # Of every edge or stripe run seen, readable or not: the share of the visible pattern decoded.
                  "decoded_of_detected": round(len(u) / max(extra.get("edges_found", extra.get("runs_found", found)), 1), 4),
                  "dropped_by_triangulation": int(len(u) - ok.sum()),
                  "albedo": "white/off frames" if white is not None else "local normalisation",
                  "time_s": {"decode": round(t1 - t0, 4), "triangulate": round(t2 - t1, 4),
                             "total": round(t2 - t0, 4)}} | extra
        return SingleCloud(pts[ok], colour[ok], feat[ok], conf[ok], xy[ok], report, extra.get("_edges"))

    def _transitions(self, img, white, off):
        pat = self.pattern
        norm, valid = normalise(img, white, off)
        window = 15
        edges = find_edges(norm, valid, local=white is None, window=window)
        edges = decode_edges(edges, pat, img.shape[:2])
        dec = edges.index >= 0
        xy = np.column_stack([edges.x[dec], edges.row[dec].astype(float)])
        u = pat.edges[edges.index[dec]] - 0.5  # continuous columns -> OpenCV pixel coordinates
        found = int(np.count_nonzero(edges.code != NO_CHANGE))
        extra = {"edges_found": int(len(edges.x)), "edges_readable": found, "edges_decoded": int(dec.sum()),
                 "chains": int(edges.segment.max() + 1) if len(edges.segment) else 0}
        self._last_edges = edges
        return xy, u, edges.index[dec], edges.confidence[dec], found, extra

    def _stripes(self, img, white, off):
        pat = self.pattern
        if white is not None:
            norm, valid = normalise(img, white, off)
            # The decoder reads 8-bit colour: the normalised image scaled so a full white is 200 counts.
            img = np.where(valid[..., None], np.clip(norm * 200.0, 0, 255), 0).astype(np.uint8)
        st = decode(img, pat.colours)
        best, share, votes, _ = debruijn_votes(st, pat)
        accept = (best >= 0) & (share >= 0.6) & (votes >= 3)
        run_ok = (st.segment >= 0)
        run_ok[run_ok] = accept[st.segment[run_ok]]
        # As for edges: a decoded stripe must fit the stripes beside it in its rows.
        run_idx = np.where(run_ok, best[np.maximum(st.segment, 0)], -1)
        run_ok &= fits_neighbours(run_idx, st.segment, row_links(st.row, st.x), len(st.seg_len))
        seg = st.segment[run_ok]
        j = best[seg]
        xy = np.column_stack([st.x[run_ok] - 0.5, st.row[run_ok].astype(float)])  # decode's pixels span [i, i+1)
        u = pat.centres[j] - 0.5
        found = int(np.count_nonzero(st.segment >= 0))
        extra = {"stripes_seen": int(len(st.seg_len)), "stripes_decoded": int(accept.sum()),
                 "runs_found": int(len(st.x))}
        return xy, u, j, share[seg], found, extra


# ---- patterns read from the projected image ------------------------------------------------------------------------

def table_from_colours(rgbs, hue_halfwidth: float = 0.03) -> "ColourTable":
    """A colour table from the projected colours alone (no trial images): each hue +-`hue_halfwidth`;
    an unsaturated one (white) told apart by saturation.  The table's classes widen half-way to their
    neighbours, so the camera's crosstalk may move a hue by about that much."""
    from .colours import ColourEntry, ColourTable, colour_name, rgb_to_hsv

    entries = []
    for rgb in rgbs:
        h, s, v = (float(c) for c in rgb_to_hsv(np.asarray(rgb, float).reshape(1, 3))[0])
        ach = s < 0.25
        entries.append(ColourEntry(colour_name(rgb), tuple(int(c) for c in rgb),
                                   (h - hue_halfwidth, h, h + hue_halfwidth),
                                   (0.0, s, 0.2) if ach else (0.45 * s, s, 1.0), (0.3, v, 1.0), ach))
    return ColourTable(entries)


def load_pattern(path, colours=None):
    """The projected pattern from its image (or a pattern JSON): transition-coded if its channels are only on
    or off and its stripes abut, else colour stripes (colours from `colours`, or from the image itself)."""
    from pathlib import Path

    from .pattern import PatternError, from_image
    from .transitions import read_transition_image

    p = Path(path)
    if p.suffix.lower() == ".json":
        return Pattern.load(p, colours)
    if not p.is_file():
        raise SingleError(f"{p}: pattern image not found")
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise SingleError(f"{p}: not an image OpenCV can read")
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    row = img[img.shape[0] // 2]
    binary = np.all((row <= 20) | (row >= 235))
    lit = row.max(axis=1) > 40
    if binary:  # channels only on or off: transition-coded if its stripes abut, of one width
        try:
            return read_transition_image(img)
        except PatternError:
            pass  # colour stripes with gaps
    if colours is None:
        runs = np.flatnonzero(np.diff(np.concatenate([[0], lit.astype(np.int8), [0]])) == 1)
        distinct = sorted({tuple(int(c) for c in row[a + 1]) for a in runs}, key=lambda c: rgb_hue(c))
        if len(distinct) < 2:
            raise PatternError(f"{p}: fewer than two stripe colours")
        colours = table_from_colours(distinct)
    pat = from_image(img, colours)
    if not pat.window:
        raise SingleError(f"{p}: its colour sequence repeats (no window names every position): one camera needs "
                          f"a coded pattern")
    return pat


def rgb_hue(rgb) -> float:
    from .colours import rgb_to_hsv

    return float(rgb_to_hsv(np.asarray(rgb, float).reshape(1, 3))[0, 0])

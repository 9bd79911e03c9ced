"""Stripe matching (paper 000, section 4.2): possible matching values from the camera-II check, greedy by priority; and the De Bruijn decoder."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .decode import Stripes
from .model import Device
from .pattern import Pattern
from .triangulate import StripeSurfaces


@dataclass
class MatchParams:
    samples: int = 16  # points per segment used for its possible matching values
    min_pmv: float = 0.6  # a candidate needs this share of its points confirmed by camera II
    z_range: tuple = (-100.0, 250.0)  # working volume in world z (mm): candidates outside are impossible
    overlap_rows: int = 3  # two segments on one projector stripe conflict if they share more rows than this
    overlap_share: float = 0.5  # ... and more than this share of the shorter one's rows
    vote_min: float = 0.6  # De Bruijn: share of a segment's window votes its code must win
    votes_min: int = 3
    centre_tol: float | None = 1.5  # camera II pixels at 1024 columns (scaled); None: the paper's colour-only check
    tie_pmv: float = 0.15  # candidates this close to the best PMV are told apart by their centre residual
    resid_ratio: float = 0.5  # ... and the best must land at most this share of the runner-up's residual


@dataclass
class Matches:
    stripe: np.ndarray  # projector stripe of each segment of camera I, -1 if unmatched
    score: np.ndarray  # its possible matching value (or De Bruijn vote share)
    by_code: np.ndarray  # matched by the De Bruijn code (bool)
    conflicts_removed: int
    candidates: int


def candidate_table(pattern: Pattern):
    """(k, J) projector stripes of each colour, -1 padded."""
    k = len(pattern.colours)
    lists = [np.flatnonzero(pattern.colour == c) for c in range(k)]
    J = max(1, max(len(x) for x in lists))
    tab = np.full((k, J), -1)
    for c, x in enumerate(lists):
        tab[c, : len(x)] = x
    return tab


def _stable_order(keys: np.ndarray, n_keys: int) -> np.ndarray:
    """Stable argsort of small non-negative integer keys (radix sort when they fit in 16 bits)."""
    return np.argsort(keys.astype(np.uint16) if n_keys < 65535 else keys, kind="stable")


def sample_runs(st: Stripes, m: int) -> np.ndarray:
    """(S, m) run indices spread evenly along each segment (repeats for short segments)."""
    S = len(st.seg_len)
    runs = np.flatnonzero(st.segment >= 0)
    order = runs[_stable_order(st.segment[runs], S)]
    first = np.zeros(S, int)
    np.cumsum(st.seg_len[:-1], out=first[1:])
    pos = np.floor((np.arange(m) + 0.5) / m * st.seg_len[:, None]).astype(int)
    return order[first[:, None] + pos]


def check_in_camera2(X: np.ndarray, cam2: Device, labels2: np.ndarray, colour: np.ndarray,
                     centres2: np.ndarray | None = None, tol: float | None = None):
    """Does camera II see `colour` at world points X? Returns (seen, match, residual) arrays.

    The paper's check is the colour alone (`tol` None).  With `centres2` (camera II's run centres) and
    `tol`, a point also has to land within `tol` pixels of the centre of the stripe it lands on: this
    is what tells the true stripe from a "ghost" stripe one pattern period away (sub-pixel residual
    against a few pixels).
    """
    nx, ny = cam2.project(X)
    h, w = labels2.shape
    with np.errstate(invalid="ignore"):
        inside = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
    ix = np.where(inside, nx, 0).astype(int)
    iy = np.where(inside, ny, 0).astype(int)
    lab = labels2[iy, ix]
    # "Seen": camera II sees stripe light there.  Dark (shadow, occlusion, out of view) is no evidence
    # either way; light of another colour is evidence against.
    seen = inside & (lab > 0)
    match = seen & (lab == colour + 1)
    if centres2 is None or tol is None:
        return seen, match, np.where(match, 0.0, np.nan)
    res = np.abs(nx - centres2[iy, ix])
    with np.errstate(invalid="ignore"):
        match &= res <= tol
    return seen, match, np.where(match, res, np.nan)


def possible_matching_values(st1: Stripes, labels2, cam1: Device, cam2: Device, surf: StripeSurfaces,
                             cand: np.ndarray, p: MatchParams, centres2=None):
    """PMV (S, J) of every segment of camera I against every projector stripe of its colour.

    Also returns the share of sample points camera II sees (S, J), the candidates (S, J) and the mean
    centre residual of the confirmed points (S, J), NaN where none.
    """
    S = len(st1.seg_len)
    idx = sample_runs(st1, p.samples)  # (S, m)
    d = cam1.rays(st1.x[idx], st1.y[idx])  # (S, m, 3)
    A, B = surf.ray_setup(cam1.centre, d)
    j = cand[st1.seg_colour]  # (S, J)
    jj = np.broadcast_to(j[:, None, :], (S, p.samples, j.shape[1]))
    t = surf.depth(A, B, np.maximum(jj, 0))  # (S, m, J)
    X = cam1.centre + t[..., None] * d[:, :, None, :]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(t) & (X[..., 2] >= p.z_range[0]) & (X[..., 2] <= p.z_range[1]) & (jj >= 0)
    colour = np.broadcast_to(st1.seg_colour[:, None, None], t.shape)
    tol = None if p.centre_tol is None else p.centre_tol * max(0.5, labels2.shape[1] / 1024)
    seen, match, res = check_in_camera2(X, cam2, labels2, colour, centres2, tol)
    match &= ok
    pmv = match.mean(axis=1)
    seen_share = (seen & ok).mean(axis=1)
    n_ok = match.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        resid = np.where(n_ok > 0, np.where(match, res, 0.0).sum(axis=1) / n_ok, np.nan)
    pmv[j < 0] = 0.0
    return pmv, seen_share, j, resid


def debruijn_votes(st: Stripes, pattern: Pattern, max_gap_factor: float = 2.5):
    """Per segment: the projector stripe its n-windows of neighbouring colours name most, that share, the
    number of votes; and per run the stripe its own windows name (-1 where none).

    In every row the runs are in order; n consecutive classified runs whose spacing is regular (no
    stripe lost between them) form a window, whose colour code names its first stripe in the pattern.
    """
    S = len(st.seg_len)
    n, k = pattern.window, len(pattern.colours)
    best = np.full(S, -1)
    share = np.zeros(S)
    votes = np.zeros(S, int)
    if not n or len(st.x) < n or S == 0:
        return best, share, votes, np.full(len(st.x), -1)
    table = np.full(k**n, -1)
    for code, pos in pattern.window_table().items():
        table[code] = pos
    gaps = np.diff(st.x)
    same = np.diff(st.row) == 0
    typical = np.median(gaps[same]) if np.any(same) else 1.0
    link = same & (gaps > 0) & (gaps < max_gap_factor * typical)
    if len(gaps) > 2:
        # A link is regular if it is not much wider than its neighbours' links (no missing stripe).
        prev = np.concatenate([[np.inf], gaps[:-1]])
        nxt = np.concatenate([gaps[1:], [np.inf]])
        local = np.minimum(np.where(same, prev, np.inf), np.where(same, nxt, np.inf))
        link &= gaps < 1.6 * np.minimum(local, max_gap_factor * typical)
    N = len(st.x)
    start = np.arange(N - n + 1)
    ok = np.ones(len(start), bool)
    code = np.zeros(len(start), int)
    for m in range(n):
        c = st.colour[start + m]
        ok &= c >= 0
        code += np.where(c >= 0, c, 0) * k**m
        if m < n - 1:
            ok &= link[start + m]
    pos = np.where(ok, table[code], -1)
    good = pos >= 0
    seg_list, j_list = [], []
    for m in range(n):
        r = start[good] + m
        seg_list.append(st.segment[r])
        j_list.append(pos[good] + m)
    seg = np.concatenate(seg_list)
    jv = np.concatenate(j_list)
    # Each run's own reading: the window centred on it where there is one, else another.
    run_j = np.full(N, -1)
    for m in [n // 2] + [m for m in range(n) if m != n // 2]:
        r = start[good] + m
        free = run_j[r] < 0
        run_j[r[free]] = pos[good][free] + m
    keep = seg >= 0
    seg, jv = seg[keep], jv[keep]
    J = len(pattern)
    cnt = np.bincount(seg * J + jv, minlength=S * J).reshape(S, J)
    best = cnt.argmax(axis=1)
    total = cnt.sum(axis=1)
    votes = cnt[np.arange(S), best]
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(total > 0, votes / total, 0.0)
    best = np.where(total > 0, best, -1)
    return best, share, votes, run_j


def greedy_match(st1: Stripes, pmv: np.ndarray, j: np.ndarray, p: MatchParams, forced=None,
                 resid: np.ndarray | None = None) -> Matches:
    """The paper's procedure: longest segment first takes its best candidate; conflicting candidates go.

    Two matches conflict when they put one projector stripe at overlapping rows of camera I.
    `forced` (S,) optionally gives a De Bruijn-decoded stripe per segment (-1 for none) that is taken
    in place of the candidates, still subject to conflicts.
    """
    S = len(st1.seg_len)
    out = np.full(S, -1)
    score = np.zeros(S)
    by_code = np.zeros(S, bool)
    alive = (pmv >= p.min_pmv) & (j >= 0)
    n_cand = int(alive.sum())
    removed = 0
    # Rows shared by every two segments of camera I: one projector stripe is seen once per row, except
    # where it falls on an object and on the floor beside it, so only a large share is a conflict.
    # A segment is a chain with one run in each of its consecutive rows, so rows shared = range overlap.
    a, b = st1.seg_rows[:, 0], st1.seg_rows[:, 1]
    shared = np.minimum(b[:, None], b[None, :]) - np.maximum(a[:, None], a[None, :]) + 1
    lens = st1.seg_len.astype(np.float32)
    limit = np.maximum(p.overlap_rows, p.overlap_share * np.minimum(lens[:, None], lens[None, :]))
    conflict = shared > limit  # (S, S)
    taken: dict[int, list] = {}  # projector stripe -> segments matched to it
    # Decoded segments first (their code names the stripe), then by length: the paper's priority.
    has_code = np.zeros(S, bool) if forced is None else forced >= 0
    order = np.lexsort((-st1.seg_len, ~has_code))
    # Python scalars in the loop: the loop runs once per segment and each step is small.
    pmv_l, j_l = pmv.tolist(), j.tolist()
    resid_l = None if resid is None else np.nan_to_num(resid, nan=np.inf).tolist()
    conf_l = conflict.tolist()

    def clashes(s, stripe):
        return any(conf_l[s][o] for o in taken.get(stripe, ()))

    for s in order.tolist():
        if has_code[s] and not clashes(s, int(forced[s])):
            out[s], score[s], by_code[s] = forced[s], 1.0, True
        else:
            cand = [c for c in np.flatnonzero(alive[s]).tolist() if not clashes(s, j_l[s][c])]
            if not cand:
                continue
            best = max(cand, key=lambda c: pmv_l[s][c])
            if resid_l is not None:
                # Near-ties in PMV: the candidate whose points land closest to camera II's stripe centres.
                close = [c for c in cand if pmv_l[s][c] >= pmv_l[s][best] - p.tie_pmv]
                close.sort(key=lambda c: resid_l[s][c])
                if resid_l[s][close[0]] < np.inf:
                    best = close[0]
                if len(close) > 1 and not resid_l[s][close[0]] < p.resid_ratio * resid_l[s][close[1]]:
                    continue  # two stripes explain camera II about equally well: leave it unmatched
            out[s], score[s] = j_l[s][best], pmv_l[s][best]
        stripe = int(out[s])
        taken.setdefault(stripe, []).append(s)
        alive[s] = False
        # Every other segment's possible match to this stripe on shared rows is now impossible.
        kill = alive & (j == stripe) & conflict[s][:, None]
        removed += int(kill.sum())
        alive &= ~kill
    return Matches(out, score, by_code, removed, n_cand)

"""The one-shot pipeline: decode both images, match stripes, triangulate camera I's points into a cloud."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import StripelineError

from .decode import decode
from .match import (MatchParams, _stable_order, candidate_table, check_in_camera2, debruijn_votes, greedy_match,
                    possible_matching_values)
from .model import Rig
from .pattern import Pattern
from .triangulate import StripeSurfaces


class ReconstructionError(StripelineError):
    """The images do not fit the rig or pattern; the message says what to fix."""


@dataclass
class Cloud:
    """Reconstructed points with where they came from, and the run's report."""

    points: np.ndarray  # (N, 3) world mm
    colour: np.ndarray  # (N, 3) uint8, camera I's colour at the point
    stripe: np.ndarray  # (N,) projector stripe
    pixel: np.ndarray  # (N, 2) sub-pixel position in camera I
    report: dict = field(default_factory=dict)
    segments: object = None  # camera I's Stripes, for evaluation against ground truth
    matches: object = None  # the Matches of camera I's segments


class Reconstructor:
    """Everything that depends only on the rig and the pattern, computed once; `run` per stereo pair."""

    def __init__(self, rig: Rig, pattern: Pattern, params: MatchParams | None = None, use_code: bool = True,
                 verify: bool = True, jump_mm: float = 5.0):
        proj = rig.projector
        if (pattern.width, pattern.height) != (proj.h_pixels, proj.v_pixels):
            raise ReconstructionError(f"pattern is {pattern.width}x{pattern.height} but the rig's projector is "
                                      f"{proj.h_pixels}x{proj.v_pixels}: make the pattern for this projector")
        self.rig = rig
        self.pattern = pattern
        self.params = params or MatchParams()
        self.surf = StripeSurfaces(proj, pattern.centres)
        self.cand = candidate_table(pattern)
        self.use_code = use_code and bool(pattern.window)
        self.verify = verify
        self.jump_mm = jump_mm
        self._sized = {}

    def _cameras(self, shape1, shape2):
        """The rig's cameras read out at the images' sizes (same sensor, other pixel count)."""
        out = []
        for cam, shape, name in ((self.rig.cam1, shape1, "CAM1"), (self.rig.cam2, shape2, "CAM2")):
            h, w = shape[:2]
            if (w, h) != (cam.h_pixels, cam.v_pixels):
                if abs(w * cam.v_pixels - h * cam.h_pixels) > max(w, h):
                    raise ReconstructionError(f"{name} is {w}x{h}, the rig's camera {cam.h_pixels}x{cam.v_pixels}: "
                                              "the aspect ratio differs, so this is not that camera")
                cam = self._sized.setdefault((name, w, h), cam.with_size(w, h))
            out.append(cam)
        return out

    def run(self, img1: np.ndarray, img2: np.ndarray) -> Cloud:
        for name, im in (("CAM1", img1), ("CAM2", img2)):
            if im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8:
                raise ReconstructionError(f"{name} must be an 8-bit colour image, got shape {im.shape} {im.dtype}")
        t0 = time.perf_counter()
        cam1, cam2 = self._cameras(img1.shape, img2.shape)
        colours = self.pattern.colours
        st1 = decode(img1, colours)
        st2 = decode(img2, colours, link=False)
        labels2, centres2 = st2.camera2_images()
        if self.params.centre_tol is None:
            centres2 = None  # the paper's check: colour alone
        t1 = time.perf_counter()
        p = self.params
        S = len(st1.seg_len)
        forced = None
        if S:
            pmv, seen, j, resid = possible_matching_values(st1, labels2, cam1, cam2, self.surf, self.cand, p,
                                                           centres2)
            if self.use_code:
                best, share, votes, run_code = debruijn_votes(st1, self.pattern)
                ok = (best >= 0) & (share >= p.vote_min) & (votes >= p.votes_min)
                col = np.argmax(j == best[:, None], axis=1)
                pm, sn = pmv[np.arange(S), col], seen[np.arange(S), col]
                with np.errstate(invalid="ignore", divide="ignore"):
                    confirmed = np.where(sn > 0, pm / sn, 0.0)
                # The two-camera check overrules the code where camera II sees the stripe and disagrees.
                ok &= ~((sn >= 0.3) & (confirmed < 0.5))
                forced = np.where(ok, best, -1)
            m = greedy_match(st1, pmv, j, p, forced, resid if centres2 is not None else None)
        else:
            m = greedy_match(st1, np.zeros((0, 1)), np.zeros((0, 1), int), p)
        t2 = time.perf_counter()
        # Triangulate every run of every matched segment against its projector stripe.
        seg = st1.segment
        runs = np.flatnonzero(seg >= 0)
        runs = runs[m.stripe[seg[runs]] >= 0]
        jr = m.stripe[seg[runs]]
        if forced is not None:
            # A code-matched segment can still carry runs of another stripe chained onto it; where a
            # run's own windows name a different stripe, that run goes.
            other = m.by_code[seg[runs]] & (run_code[runs] >= 0) & (run_code[runs] != jr)
            runs, jr = runs[~other], jr[~other]
        d = cam1.rays(st1.x[runs], st1.y[runs])
        A, B = self.surf.ray_setup(cam1.centre, d)
        t = self.surf.depth(A, B, jr)
        X = cam1.centre + t[:, None] * d
        with np.errstate(invalid="ignore"):
            good = np.isfinite(t) & (X[:, 2] >= p.z_range[0]) & (X[:, 2] <= p.z_range[1])
        runs, X, jr = runs[good], X[good], jr[good]
        rejected = 0
        col = self.pattern.colour[jr]
        tol = None if centres2 is None else p.centre_tol * max(0.5, img2.shape[1] / 1024)
        seen, agree, _ = check_in_camera2(X, cam2, labels2, col, centres2, tol)
        if self.verify and len(X):
            # Point by point, camera II must not contradict: where it sees stripe light at the point, the
            # colour (and centre) must agree.
            keep = ~seen | agree
            rejected = int((~keep).sum())
            runs, X, jr, seen, agree = runs[keep], X[keep], jr[keep], seen[keep], agree[keep]
        runs, X, jr, dropped = continuity_filter(st1.segment[runs], runs, X, jr, cam1.centre, self.jump_mm)
        px = np.stack([st1.x[runs], st1.y[runs]], axis=1)
        xi = np.clip(px[:, 0].astype(int), 0, img1.shape[1] - 1)
        colour = img1[st1.row[runs], xi]
        t3 = time.perf_counter()
        report = {
            "points": int(len(X)),
            "stripes_seen": int(S),
            "stripes_matched": int((m.stripe >= 0).sum()),
            "matched_by_code": int(m.by_code.sum()),
            "projector_stripes_found": int(len(np.unique(m.stripe[m.stripe >= 0]))),
            "possible_matches": m.candidates,
            "conflicts_removed": m.conflicts_removed,
            "points_rejected_by_cam2": rejected,
            "points_rejected_by_continuity": dropped,
            "pattern": {"kind": self.pattern.kind, "stripes": len(self.pattern), "window": self.pattern.window},
            "time_s": {"decode": round(t1 - t0, 5), "match": round(t2 - t1, 5),
                       "triangulate": round(t3 - t2, 5), "total": round(t3 - t0, 5)},
        }
        return Cloud(X, colour, jr, px, report, st1, m)


def continuity_filter(seg, runs, X, jr, origin, jump_mm: float, min_piece: int = 5):
    """Keep of each segment only its longest depth-continuous piece (the one that carried the match).

    Runs are chained only where they overlap row to row, so a real depth step on the surface shows as
    a new segment; a jump of more than `jump_mm` along the ray *inside* a segment means runs of another
    stripe were chained onto it (where two stripes of one colour meet at an occlusion), and camera II
    cannot always tell: such runs triangulated with the wrong stripe can land on a "ghost" that looks
    right to it.  Pieces under `min_piece` points go too.
    """
    if len(runs) == 0 or not jump_mm:
        return runs, X, jr, 0
    o = _stable_order(seg, int(seg.max()) + 1)  # stable: row order kept within each segment
    dx = X[o] - origin
    t = np.sqrt(np.einsum("ij,ij->i", dx, dx))
    s = seg[o]
    cut = np.concatenate([[True], (s[1:] != s[:-1]) | (np.abs(np.diff(t)) > jump_mm)])
    piece = np.cumsum(cut) - 1
    plen = np.bincount(piece)
    pseg = s[cut]
    # The longest piece of each segment: sort pieces by (segment, -length) and take the first of each.
    po = np.lexsort((-plen, pseg))
    keep_piece = np.zeros(len(plen), bool)
    keep_piece[po[np.concatenate([[True], pseg[po][1:] != pseg[po][:-1]])]] = True
    keep_piece &= plen >= min_piece
    keep = np.zeros(len(runs), bool)
    keep[o] = keep_piece[piece]
    return runs[keep], X[keep], jr[keep], int((~keep).sum())

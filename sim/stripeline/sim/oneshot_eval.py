"""Scoring a one-shot reconstruction against the renderer's ground truth: stripes matched right, point error."""

from __future__ import annotations

import numpy as np

from stripeline.edge.oneshot.model import Device
from stripeline.edge.oneshot.pattern import Pattern
from stripeline.edge.oneshot.reconstruct import Cloud

from .oneshot_render import Capture, Scene


def true_stripe_of_runs(st, capture: Capture, pattern: Pattern) -> np.ndarray:
    """Projector stripe truly lighting each run's centre (-1 where it is between stripes or unlit)."""
    u_img = capture.proj_u
    h, w = u_img.shape
    xs = st.x - 0.5
    i0 = np.clip(np.floor(xs).astype(int), 0, w - 1)
    i1 = np.clip(i0 + 1, 0, w - 1)
    f = xs - np.floor(xs)
    u = u_img[st.row, i0] * (1 - f) + u_img[st.row, i1] * f
    j = np.clip(np.searchsorted(pattern.x1, u, side="right"), 0, len(pattern) - 1)
    with np.errstate(invalid="ignore"):
        inside = np.isfinite(u) & (u >= pattern.x0[j] - 1.0) & (u <= pattern.x1[j] + 1.0)
    return np.where(inside, j, -1)


def evaluate(cloud: Cloud, capture1: Capture, scene: Scene, cam1: Device, pattern: Pattern,
             min_share: float = 0.8) -> dict:
    """Share of visible stripes matched correctly, wrong matches, and the point error (mm).

    A segment of camera I is a visible stripe when at least `min_share` of its runs truly lie on one
    projector stripe; it is matched correctly when the matcher gave it that stripe.  The point error is
    measured along each point's own camera ray against the exact scene surface.
    """
    st, m = cloud.segments, cloud.matches
    S = len(st.seg_len)
    truth = true_stripe_of_runs(st, capture1, pattern)
    seg_true = np.full(S, -1)
    for s in range(S):  # S is a few hundred at most
        t = truth[st.segment == s]
        vals, cnt = np.unique(t[t >= 0], return_counts=True)
        if len(vals) and cnt.max() >= min_share * len(t):
            seg_true[s] = vals[cnt.argmax()]
    visible = seg_true >= 0
    matched = m.stripe >= 0
    correct = visible & matched & (m.stripe == seg_true)
    wrong = visible & matched & (m.stripe != seg_true)
    # Distance to the nearest true surface: a point seen at a silhouette pixel is on the surface behind
    # the edge (its light came from there), which an along-the-ray comparison would count as an error.
    err = scene.distance(cloud.points)
    seg_of_point = st.segment[_run_index(st, cloud.pixel)] if len(cloud.points) else np.zeros(0, int)
    e_right = err[correct[seg_of_point]] if len(seg_of_point) else np.zeros(0)
    return {
        "visible_stripes": int(visible.sum()),
        "matched_correctly": int(correct.sum()),
        "matched_wrongly": int(wrong.sum()),
        "share_correct": float(correct.sum() / max(1, visible.sum())),
        "points": int(len(cloud.points)),
        "rms_mm": float(np.sqrt(np.mean(err**2))) if len(err) else float("nan"),
        "rms_correct_mm": float(np.sqrt(np.mean(e_right**2))) if len(e_right) else float("nan"),
        "max_abs_mm": float(np.abs(err).max()) if len(err) else float("nan"),
        "p99_abs_mm": float(np.percentile(np.abs(err), 99)) if len(err) else float("nan"),
    }


def _run_index(st, pixel):
    """Index of the run each cloud point came from (rows and centres identify it)."""
    key_runs = st.row.astype(np.int64) * 1_000_000 + np.rint(st.x * 1000).astype(np.int64)
    key_pts = np.rint(pixel[:, 1] - 0.5).astype(np.int64) * 1_000_000 + np.rint(pixel[:, 0] * 1000).astype(np.int64)
    order = np.argsort(key_runs)
    pos = np.searchsorted(key_runs[order], key_pts)
    return order[np.clip(pos, 0, len(order) - 1)]

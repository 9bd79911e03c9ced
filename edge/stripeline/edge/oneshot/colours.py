"""Colour selection (paper 000, section 4.1, Table 1): hue statistics of trial colours, the selected colour table, and the classifier."""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import StripelineError

LEVELS = (0, 30, 55, 80, 105, 130, 155, 180, 205, 230, 255)  # the paper's 11 levels per component


class ColourError(StripelineError):
    """Colour trials or a colour table are unusable; the message says which and what to change."""


def rgb_to_hsv(rgb) -> np.ndarray:
    """RGB (..., 3) in 0-255 to HSV (..., 3) with hue, saturation and value in [0, 1]."""
    a = np.asarray(rgb, np.float32).reshape(-1, 1, 3) / 255.0
    hsv = cv2.cvtColor(a, cv2.COLOR_RGB2HSV).reshape(np.shape(rgb))
    hsv[..., 0] /= 360.0
    return hsv


def colour_name(rgb) -> str:
    """A plain name for an input colour, from its own hue and saturation (for tables a person reads)."""
    h, s, v = colorsys.rgb_to_hsv(*(c / 255.0 for c in rgb))
    if s < 0.35:
        return "white" if v > 0.5 else "grey"
    names = [(0.04, "red"), (0.12, "orange"), (0.2, "yellow"), (0.45, "green"), (0.55, "cyan"),
             (0.72, "blue"), (0.92, "magenta"), (1.01, "red")]
    return next(n for lim, n in names if h < lim)


def _circ_stats(h: np.ndarray):
    """Circular mean of hues in [0, 1) and the min/max unwrapped around it (min may be < 0, max > 1)."""
    ang = h * 2 * np.pi
    mean = (np.arctan2(np.sin(ang).mean(), np.cos(ang).mean()) / (2 * np.pi)) % 1.0
    off = (h - mean + 0.5) % 1.0 - 0.5
    return float(mean + off.min()), float(mean), float(mean + off.max())


def sample_points(image: np.ndarray, count: int = 15, rel: float = 0.5) -> np.ndarray:
    """`count` pixels (RGB) spread over the lit part of a trial image (value >= rel x the image's 99th pct)."""
    v = image.max(axis=2).astype(np.float32)
    thr = rel * np.percentile(v, 99)
    idx = np.flatnonzero(v.ravel() >= max(thr, 1.0))
    if len(idx) < count:
        raise ColourError(f"trial image has only {len(idx)} lit pixels; need {count}: light the panel")
    pick = idx[np.linspace(0, len(idx) - 1, count).round().astype(int)]
    return image.reshape(-1, 3)[pick]


@dataclass
class ColourStats:
    """Hue, saturation and value (min, mean, max) of one input colour over its sample points."""

    rgb: tuple
    hue: tuple
    sat: tuple
    val: tuple

    @classmethod
    def from_samples(cls, rgb, samples_rgb) -> "ColourStats":
        hsv = rgb_to_hsv(samples_rgb)
        s, v = hsv[:, 1], hsv[:, 2]
        return cls(tuple(int(c) for c in rgb), _circ_stats(hsv[:, 0]),
                   (float(s.min()), float(s.mean()), float(s.max())),
                   (float(v.min()), float(v.mean()), float(v.max())))


@dataclass
class ColourEntry:
    """One colour of the pattern: its input RGB, measured HSV ranges, and whether hue is meaningless (white)."""

    name: str
    rgb: tuple
    hue: tuple
    sat: tuple
    val: tuple
    achromatic: bool = False

    def to_dict(self):
        r = lambda t: [round(float(x), 4) for x in t]  # noqa: E731
        return {"name": self.name, "rgb": list(self.rgb), "hue": r(self.hue), "sat": r(self.sat),
                "val": r(self.val), "achromatic": self.achromatic}

    @classmethod
    def from_dict(cls, d, where):
        try:
            return cls(str(d["name"]), tuple(int(c) for c in d["rgb"]), tuple(map(float, d["hue"])),
                       tuple(map(float, d["sat"])), tuple(map(float, d["val"])), bool(d.get("achromatic", False)))
        except (KeyError, TypeError, ValueError) as exc:
            raise ColourError(f"{where}: a colour needs name, rgb, hue/sat/val [min, mean, max] ({exc})") from None


class ColourTable:
    """The pattern's colours and the hue/saturation rules that classify a measured colour into one of them."""

    def __init__(self, entries, guard: float = 0.06):
        if len(entries) < 2:
            raise ColourError("a colour table needs at least two colours")
        self.entries = list(entries)
        self.guard = guard
        chrom = [i for i, e in enumerate(self.entries) if not e.achromatic]
        ach = [i for i, e in enumerate(self.entries) if e.achromatic]
        if len(ach) > 1:
            raise ColourError("a colour table can hold only one achromatic (white) colour")
        self.white = ach[0] if ach else -1
        # Saturation split between white and the chromatic colours: halfway between their ranges.
        smin = min((self.entries[i].sat[0] for i in chrom), default=1.0)
        self.s_split = (self.entries[self.white].sat[2] + smin) / 2 if ach else 0.5 * smin
        # Hue decision boundaries: halfway between neighbouring ranges on the hue circle.
        order = sorted(chrom, key=lambda i: self.entries[i].hue[1] % 1.0)
        self.hue_order = order
        lo, hi = [], []
        for j, i in enumerate(order):
            e = self.entries[i]
            prv = self.entries[order[j - 1]]
            nxt = self.entries[order[(j + 1) % len(order)]]
            gap_lo = ((e.hue[0] - prv.hue[2]) % 1.0) if len(order) > 1 else 1.0
            gap_hi = ((nxt.hue[0] - e.hue[2]) % 1.0) if len(order) > 1 else 1.0
            lo.append(e.hue[0] - min(gap_lo / 2, guard))
            hi.append(e.hue[2] + min(gap_hi / 2, guard))
        self._lo = np.array(lo)
        self._hi = np.array(hi)
        self._idx = np.array(order)
        self._lut = self._build_lut()

    def __len__(self):
        return len(self.entries)

    @property
    def names(self):
        return [e.name for e in self.entries]

    def classify_hs(self, h, s) -> np.ndarray:
        """Class index (or -1) of hues h in [0, 1) and saturations s."""
        h = np.asarray(h, float)
        s = np.asarray(s, float)
        out = np.full(h.shape, -1, np.int16)
        for lo, hi, i in zip(self._lo, self._hi, self._idx):
            inside = ((h - lo) % 1.0) <= (hi - lo)
            out = np.where(inside & (out < 0), i, out)
        out = np.where(s < self.s_split, self.white, out)
        return out

    def _build_lut(self):
        """Class over (hue in 0.5-degree steps, saturation in 1/255 steps) for fast per-pixel use."""
        h = (np.arange(720) + 0.5) / 720
        s = np.arange(256) / 255
        hh, ss = np.meshgrid(h, s, indexing="ij")
        return self.classify_hs(hh, ss).astype(np.int8)

    def classify_rgb(self, rgb) -> np.ndarray:
        """Class index (or -1) of RGB colours (..., 3) 0-255; uses the hue/saturation look-up table."""
        hsv = rgb_to_hsv(rgb)
        hi = np.clip((hsv[..., 0] * 720).astype(int), 0, 719)
        si = np.clip(np.rint(hsv[..., 1] * 255).astype(int), 0, 255)
        return self._lut[hi, si]

    def classify_rgb_fast(self, rgb) -> np.ndarray:
        """As classify_rgb, through a 6-bit-per-channel RGB look-up table built on first use.

        Quantising to 4 counts moves a hue by under 0.01, far inside the gaps between the classes.
        """
        if getattr(self, "_lut3", None) is None:
            q = (np.arange(64) * 4 + 2).astype(np.float32)
            grid = np.stack(np.meshgrid(q, q, q, indexing="ij"), axis=-1).reshape(-1, 3)
            self._lut3 = self.classify_rgb(grid).astype(np.int8)
        rgb = np.asarray(rgb).astype(np.int32, copy=False)
        return self._lut3[((rgb[:, 0] >> 2) << 12) | ((rgb[:, 1] >> 2) << 6) | (rgb[:, 2] >> 2)]

    def to_dict(self):
        return {"format": "stripeline-oneshot-colours/1", "guard": self.guard,
                "colours": [e.to_dict() for e in self.entries]}

    @classmethod
    def from_dict(cls, d, where="colours"):
        if not isinstance(d, dict) or not isinstance(d.get("colours"), list):
            raise ColourError(f"{where}: expected an object with a 'colours' list")
        return cls([ColourEntry.from_dict(c, f"{where}.colours[{i}]") for i, c in enumerate(d["colours"])],
                   float(d.get("guard", 0.06)))


def _prune(lo, hi):
    """Indices of arcs that contain no other arc (only those can be in a largest disjoint set)."""
    start = lo % 1.0
    end = start + (hi - lo)
    order = np.lexsort((-end, start))  # by start, and for equal starts the longest first
    keep = []
    best_end = np.inf
    for i in order[::-1]:  # from the last start backwards: keep an arc if it ends before all later ones
        if end[i] < best_end:
            keep.append(i)
            best_end = end[i]
    return np.array(sorted(keep, key=lambda i: start[i]), int)


def _max_arcs(lo, hi, margin):
    """Largest set of hue arcs [lo, hi] (unwrapped) that stay `margin` apart on the circle; indices."""
    keep = _prune(lo, hi)
    lo, hi = lo[keep], hi[keep]
    length = hi - lo + margin
    best = []
    for i in range(len(lo)):
        # Arc i opens the circle at its start; the others must end before the circle closes on it.
        a = (lo - lo[i]) % 1.0
        a[i] = 0.0
        b = a + length
        cand = np.flatnonzero(b <= 1.0 + 1e-12)
        cand = cand[np.argsort(b[cand], kind="stable")]
        chosen, end = [i], b[i]
        for j in cand:
            if a[j] >= end and j != i:
                chosen.append(j)
                end = b[j]
        if len(chosen) > len(best):
            best = chosen
    return [int(keep[j]) for j in best]


def merge_stats(stats) -> list:
    """One entry per input colour: the union of its ranges over the cameras (the means averaged)."""
    by = {}
    for s in stats:
        by.setdefault(s.rgb, []).append(s)
    out = []
    for rgb, group in by.items():
        hm = _circ_stats(np.array([g.hue[1] % 1.0 for g in group]))[1]
        lo = min(hm + ((g.hue[0] - hm + 0.5) % 1.0 - 0.5) for g in group)
        hi = max(hm + ((g.hue[2] - hm + 0.5) % 1.0 - 0.5) for g in group)
        agg = lambda k: (min(getattr(g, k)[0] for g in group),  # noqa: E731
                         float(np.mean([getattr(g, k)[1] for g in group])), max(getattr(g, k)[2] for g in group))
        out.append(ColourStats(rgb, (lo, hm, hi), agg("sat"), agg("val")))
    return out


def select_colours(stats, count: int | None = None, v_min: float = 0.5, s_min: float = 0.4,
                   white_s_max: float = 0.2, include_white: bool = True) -> ColourTable:
    """Pick colours whose hue ranges do not overlap (the paper's rule), best separated if `count` is given.

    Candidates need mean value >= v_min; chromatic ones mean saturation >= s_min.  Low-saturation bright
    colours (max saturation <= white_s_max) are achromatic: at most one (the brightest) is kept as white,
    told apart by saturation rather than hue.  Without `count` the result is the largest non-overlapping set;
    with it, the set of `count` colours whose ranges keep the widest common margin.
    """
    stats = list(stats)
    white = None
    if include_white:
        whites = [s for s in stats if s.sat[2] <= white_s_max and s.val[1] >= max(v_min, 0.6)]
        if whites:
            vmax = max(s.val[1] for s in whites)
            white = min((s for s in whites if s.val[1] >= 0.85 * vmax), key=lambda s: s.sat[1])
    chrom = [s for s in stats if s.val[1] >= v_min and s.sat[1] >= s_min]
    if len(chrom) < 2:
        raise ColourError(f"only {len(chrom)} trial colours are bright (V >= {v_min}) and saturated "
                          f"(S >= {s_min}); check the trial images or lower v_min/s_min")
    lo = np.array([s.hue[0] for s in chrom])
    hi = np.array([s.hue[2] for s in chrom])
    want = None if count is None else count - (1 if white is not None else 0)
    if want is None:
        pick = _max_arcs(lo, hi, 0.0)
    else:
        if len(_max_arcs(lo, hi, 0.0)) < want:
            raise ColourError(f"no {count} trial colours have non-overlapping hue ranges; ask for fewer")
        a, b = 0.0, 1.0 / want
        for _ in range(14):  # bisection on the margin
            m = (a + b) / 2
            if len(_max_arcs(lo, hi, m)) >= want:
                a = m
            else:
                b = m
        pick = _max_arcs(lo, hi, a)[:want]
    chosen = sorted((chrom[i] for i in pick), key=lambda s: s.hue[1])
    entries = [ColourEntry(colour_name(s.rgb), s.rgb, s.hue, s.sat, s.val) for s in chosen]
    if white is not None:
        entries.insert(0, ColourEntry("white", white.rgb, white.hue, white.sat, white.val, True))
    seen = {}
    for e in entries:  # distinct names, for tables and the PLY/JSON a person reads
        k = seen.get(e.name, 0)
        seen[e.name] = k + 1
        if k:
            e.name = f"{e.name}{k + 1}"
    return ColourTable(entries)


def paper_table() -> ColourTable:
    """The paper's Table 1 as a colour table (its camera's hues; for reading, not for this renderer)."""
    rows = [("orange", (180, 130, 0), (0.154, 0.183, 0.212), (0.102, 0.198, 0.352), (0.482, 0.881, 1.0)),
            ("green", (0, 155, 55), (0.284, 0.335, 0.370), (0.118, 0.195, 0.383), (0.855, 0.988, 1.0)),
            ("white", (205, 180, 255), (0.467, 0.498, 0.500), (0.086, 0.125, 0.184), (1.0, 1.0, 1.0)),
            ("blue", (0, 0, 230), (0.614, 0.623, 0.634), (0.549, 0.752, 0.934), (0.694, 0.889, 1.0)),
            ("magenta", (205, 0, 180), (0.715, 0.736, 0.763), (0.494, 0.636, 0.789), (0.671, 0.832, 1.0)),
            ("red", (255, 80, 80), (0.907, 0.954, 0.987), (0.290, 0.392, 0.504), (0.357, 0.569, 0.874))]
    # In the paper white is told apart by hue like the others; keep it so (achromatic=False).
    return ColourTable([ColourEntry(*r) for r in rows])

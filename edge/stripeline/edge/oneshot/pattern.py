"""Stripe patterns: the paper's 66-stripe six-colour sequence, De Bruijn sequences, and patterns read from an image."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import StripelineError

from .colours import ColourError, ColourTable

PATTERN_FORMAT = "stripeline-oneshot-pattern/1"
PAPER_ORDER = ("white", "red", "green", "blue", "magenta", "orange")


class PatternError(StripelineError):
    """A pattern file or image is unusable; the message says what is wrong."""


def de_bruijn(k: int, n: int) -> list[int]:
    """The lexicographically least De Bruijn sequence B(k, n) (cyclic; every n-window appears once)."""
    a = [0] * (k * n)
    seq: list[int] = []

    def db(t, p):
        if t > n:
            if n % p == 0:
                seq.extend(a[1:p + 1])
        else:
            a[t] = a[t - p]
            db(t + 1, p)
            for j in range(a[t - p] + 1, k):
                a[t] = j
                db(t + 1, t)

    db(1, 1)
    return seq


@dataclass
class Pattern:
    """Vertical stripes on the projector: columns [x0, x1) in continuous pixel units, colour index each."""

    width: int
    height: int
    x0: np.ndarray
    x1: np.ndarray
    colour: np.ndarray
    colours: ColourTable
    kind: str = "paper"
    window: int | None = None  # n when every n consecutive colours name one position (coded pattern)

    def __post_init__(self):
        self.x0 = np.asarray(self.x0, float)
        self.x1 = np.asarray(self.x1, float)
        self.colour = np.asarray(self.colour, int)
        if not (len(self.x0) == len(self.x1) == len(self.colour)) or len(self.x0) == 0:
            raise PatternError("pattern: x0, x1 and colour must be equal-length, non-empty lists")
        if np.any(self.x1 <= self.x0) or np.any(np.diff(self.x0) <= 0):
            raise PatternError("pattern: stripes must have x1 > x0 and run left to right")
        if self.colour.min() < 0 or self.colour.max() >= len(self.colours):
            raise PatternError(f"pattern: colour indices must be 0..{len(self.colours) - 1}")
        if self.window is None:
            self.window = unique_window(self.colour, len(self.colours))

    @property
    def centres(self) -> np.ndarray:
        return (self.x0 + self.x1) / 2

    def __len__(self):
        return len(self.x0)

    def window_table(self) -> dict:
        """Code of every n-window of colours (base k, first stripe lowest) -> index of its first stripe."""
        n, k = self.window, len(self.colours)
        if not n:
            return {}
        w = np.lib.stride_tricks.sliding_window_view(self.colour, n)
        codes = (w * (k ** np.arange(n))).sum(axis=1)
        return {int(c): i for i, c in enumerate(codes)}

    def to_image(self) -> np.ndarray:
        """The projector image (RGB uint8); stripe edges at fractional columns are anti-aliased."""
        cols = np.arange(self.width) + 0.5
        row = np.zeros((self.width, 3), np.float32)
        rgb = np.array([e.rgb for e in self.colours.entries], np.float32)
        for a, b, c in zip(self.x0, self.x1, self.colour):
            cover = np.clip(np.minimum(cols + 0.5, b) - np.maximum(cols - 0.5, a), 0, 1)
            row += cover[:, None] * rgb[c]
        row = np.clip(np.rint(row), 0, 255).astype(np.uint8)
        return np.ascontiguousarray(np.broadcast_to(row, (self.height, self.width, 3)))

    def to_dict(self):
        return {"format": PATTERN_FORMAT, "kind": self.kind, "width": self.width, "height": self.height,
                "window": self.window, "colours": self.colours.to_dict()["colours"],
                "stripes": [[float(a), float(b), int(c)] for a, b, c in zip(self.x0, self.x1, self.colour)]}

    def save(self, path):
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def from_dict(cls, d, where="pattern"):
        if not isinstance(d, dict) or d.get("format") != PATTERN_FORMAT:
            raise PatternError(f"{where}: not a {PATTERN_FORMAT} file (make one with `stripeline oneshot pattern`)")
        try:
            st = np.asarray(d["stripes"], float).reshape(-1, 3)
            table = ColourTable.from_dict({"colours": d["colours"]}, where)
            return cls(int(d["width"]), int(d["height"]), st[:, 0], st[:, 1], st[:, 2].astype(int), table,
                       str(d.get("kind", "paper")), d.get("window"))
        except (KeyError, TypeError, ValueError) as exc:
            raise PatternError(f"{where}: {exc}") from None

    @classmethod
    def load(cls, path, colours: ColourTable | None = None) -> "Pattern":
        """A pattern JSON, or an image of what was projected (needs `colours` to name its colours)."""
        p = Path(path)
        if not p.exists():
            raise PatternError(f"{p}: pattern file not found")
        if p.suffix.lower() == ".json":
            try:
                return cls.from_dict(json.loads(p.read_text()), str(p))
            except json.JSONDecodeError as exc:
                raise PatternError(f"{p}: not valid JSON ({exc})") from None
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise PatternError(f"{p}: neither a pattern JSON nor an image OpenCV can read")
        if colours is None:
            raise PatternError(f"{p}: a pattern image needs the colour table too (--colours FILE)")
        return from_image(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), colours)


def unique_window(colour, k: int, max_n: int = 6) -> int | None:
    """Smallest n such that every n consecutive colours occur once in the sequence (None if none <= max_n)."""
    colour = np.asarray(colour)
    for n in range(1, min(max_n, len(colour)) + 1):
        w = np.lib.stride_tricks.sliding_window_view(colour, n)
        codes = (w * (k ** np.arange(n))).sum(axis=1)
        if len(np.unique(codes)) == len(codes):
            return n
    return None


def _layout(count, width, gap, proj_width):
    pitch = width + gap
    total = count * pitch - gap
    if total > proj_width:
        raise PatternError(f"{count} stripes of width {width} and gap {gap} need {total} columns; "
                           f"the projector has {proj_width}: use fewer or narrower stripes")
    x0 = (proj_width - total) / 2 + np.arange(count) * pitch
    return np.floor(x0), np.floor(x0) + width


def paper_pattern(colours: ColourTable, count: int = 66, width: int = 8, gap: int = 7,
                  proj_width: int = 1024, proj_height: int = 768, order=PAPER_ORDER) -> Pattern:
    """The paper's multi-line pattern: colours repeated in a fixed order, left to right."""
    names = colours.names
    idx = [names.index(n) for n in order if n in names]
    if len(idx) != len(names):
        idx = list(range(len(names)))  # table without the paper's names: its own order
    x0, x1 = _layout(count, width, gap, proj_width)
    seq = np.array([idx[i % len(idx)] for i in range(count)])
    return Pattern(proj_width, proj_height, x0, x1, seq, colours, "paper", None)


def debruijn_pattern(colours: ColourTable, n: int = 3, count: int | None = None, width: int = 8,
                     gap: int = 7, proj_width: int = 1024, proj_height: int = 768) -> Pattern:
    """A De Bruijn-coded pattern: every n consecutive stripe colours identify the position."""
    k = len(colours)
    seq = de_bruijn(k, n)
    seq = seq + seq[: n - 1]  # the cyclic sequence unrolled: k**n windows in k**n + n - 1 stripes
    if count is None:
        count = min(len(seq), (proj_width + gap) // (width + gap))
    if count > len(seq):
        raise PatternError(f"B({k},{n}) has only {len(seq)} stripes; raise n or k, or ask for fewer")
    x0, x1 = _layout(count, width, gap, proj_width)
    return Pattern(proj_width, proj_height, x0, x1, np.array(seq[:count]), colours, "debruijn", n)


def from_image(img: np.ndarray, colours: ColourTable, threshold: int = 40) -> Pattern:
    """Read the stripe sequence from a projected image: its rows must agree; colours name the stripes."""
    h, w = img.shape[:2]
    lit = img.max(axis=2) > threshold
    rows = np.linspace(0, h - 1, 9).round().astype(int)
    ref = lit[h // 2]
    bad = [int(r) for r in rows if np.count_nonzero(lit[r] != ref) > 2]
    if bad:
        raise PatternError(f"pattern image rows {bad} differ from the middle row: stripes must be vertical")
    edges = np.diff(np.concatenate([[0], ref.astype(np.int8), [0]]))
    x0 = np.flatnonzero(edges == 1)
    x1 = np.flatnonzero(edges == -1)
    if len(x0) < 2:
        raise PatternError("pattern image has fewer than two stripes (bright runs along its middle row)")
    table_rgb = np.array([e.rgb for e in colours.entries], float)
    colour = []
    for a, b in zip(x0, x1):
        mean = img[h // 2, a:b].reshape(-1, 3).astype(float).mean(axis=0)
        dist = np.linalg.norm(table_rgb - mean, axis=1)
        if dist.min() > 60:
            raise ColourError(f"pattern image stripe at columns {a}-{b} has colour {mean.round().tolist()}, "
                              "not in the colour table")
        colour.append(int(dist.argmin()))
    return Pattern(w, h, x0, x1, np.array(colour), colours, "image", None)

"""Transition-coded stripes (Zhang, Curless and Seitz 2002): each edge's colour change is a symbol of a De Bruijn sequence.

Stripes abut (no gaps); each is one of the eight colours with R, G, B each on or off, and each edge flips a
chosen set of channels (the XOR mask is the De Bruijn symbol, so every n neighbouring edges name their
place).  Seen in a camera, an edge's symbol is the sign of the change of each channel (+, - or none); the
signs also carry the direction of each flip, so a misread edge rarely still forms a window of the pattern.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .pattern import PatternError, de_bruijn

# The flip masks used as symbols (bit 0 red, 1 green, 2 blue): the three single flips and two double ones.
DEFAULT_MASKS = (1, 2, 4, 3, 6)


def signed_code(signs: np.ndarray) -> np.ndarray:
    """Code 0..26 of per-channel changes (..., 3) in {-1, 0, +1}; 13 is 'no change'."""
    s = np.asarray(signs, int) + 1
    return s[..., 0] + 3 * s[..., 1] + 9 * s[..., 2]


NO_CHANGE = 13


@dataclass
class TransitionPattern:
    """Abutting vertical stripes: stripe i covers columns [x0 + i w, x0 + (i+1) w); colour bits per stripe."""

    width: int
    height: int
    x0: int
    stripe_width: int
    bits: np.ndarray  # (N, 3) 0/1 per channel
    window: int | None = None
    kind: str = "transitions"

    def __post_init__(self):
        self.bits = np.asarray(self.bits, int).reshape(-1, 3)
        if len(self.bits) < 3:
            raise PatternError("transition pattern: needs at least three stripes")
        if np.any(np.all(self.bits[1:] == self.bits[:-1], axis=1)):
            raise PatternError("transition pattern: neighbouring stripes must differ (every edge a colour change)")
        if self.x0 < 0 or self.x0 + len(self.bits) * self.stripe_width > self.width:
            raise PatternError("transition pattern: stripes run past the projector image")
        if self.window is None:
            self.window = _unique_window(self.codes())
        if self.window is None:
            raise PatternError("transition pattern: no window of up to 6 edges names every position")

    def __len__(self):
        return len(self.bits) - 1  # edges between stripes

    @property
    def edges(self) -> np.ndarray:
        """Edge positions in continuous projector columns (column c spans [c, c+1))."""
        return self.x0 + self.stripe_width * np.arange(1, len(self.bits), dtype=float)

    def codes(self) -> np.ndarray:
        """Signed code of each edge (left stripe -> right stripe)."""
        return signed_code(self.bits[1:] - self.bits[:-1])

    def window_lookup(self) -> np.ndarray:
        """Array over window codes (27**n): index of the window's first edge, -1 where no window has that code."""
        n = self.window
        c = self.codes()
        table = np.full(27 ** n, -1, np.int32)
        w = np.lib.stride_tricks.sliding_window_view(c, n)
        table[(w * (27 ** np.arange(n))).sum(axis=1)] = np.arange(len(w))
        return table

    def to_image(self) -> np.ndarray:
        img = np.zeros((self.height, self.width, 3), np.uint8)
        for i, b in enumerate(self.bits):
            a = self.x0 + i * self.stripe_width
            img[:, a:a + self.stripe_width] = np.asarray(b, np.uint8) * 255
        return img


def _unique_window(codes, max_n: int = 6):
    for n in range(1, min(max_n, len(codes)) + 1):
        w = np.lib.stride_tricks.sliding_window_view(codes, n)
        k = (w * (27 ** np.arange(n))).sum(axis=1)
        if len(np.unique(k)) == len(k):
            return n
    return None


def transition_pattern(n: int = 3, masks=DEFAULT_MASKS, stripe_width: int = 8, proj_width: int = 1024,
                       proj_height: int = 768, start=(1, 0, 1), count: int | None = None) -> TransitionPattern:
    """The De Bruijn sequence B(len(masks), n) of flip masks from stripe colour `start`, centred on the projector."""
    k = len(masks)
    if k < 2 or any(not 1 <= m <= 7 for m in masks) or len(set(masks)) != k:
        raise PatternError("transition pattern: masks must be 2..7 distinct values 1..7 (bit 0 red, 1 green, 2 blue)")
    seq = de_bruijn(k, n)
    seq = seq + seq[: n - 1]  # unrolled: every window of the cycle, k**n of them
    fit = proj_width // stripe_width - 1
    count = min(len(seq), fit) if count is None else count
    if count > min(len(seq), fit):
        raise PatternError(f"transition pattern: only {min(len(seq), fit)} edges fit or exist, asked {count}")
    bits = [np.asarray(start, int)]
    for s in seq[:count]:
        m = masks[s]
        bits.append(bits[-1] ^ np.array([m & 1, (m >> 1) & 1, (m >> 2) & 1]))
    while not np.any(bits[-1]):  # a black last stripe would merge with the dark margin: end before it
        bits.pop()
    total = len(bits) * stripe_width
    return TransitionPattern(proj_width, proj_height, (proj_width - total) // 2, stripe_width, np.array(bits), n)


def read_transition_image(img: np.ndarray) -> TransitionPattern:
    """The pattern from the projected image itself: channels on (>= 128) or off, rows must agree, stripes equal."""
    h, w = img.shape[:2]
    on = (img >= 128).astype(int)
    mid = on[h // 2]
    rows = np.linspace(0, h - 1, 9).round().astype(int)
    bad = [int(r) for r in rows if np.any(on[r] != mid)]
    if bad:
        raise PatternError(f"pattern image rows {bad} differ from the middle row: stripes must be vertical")
    if np.any((img[h // 2] > 20) & (img[h // 2] < 235)):
        raise PatternError("pattern image: a transition pattern has channels fully on (255) or off (0) only")
    change = np.flatnonzero(np.any(mid[1:] != mid[:-1], axis=1)) + 1  # first column of each new run
    bounds = np.concatenate([[0], change, [w]])
    runs = [(a, b) for a, b in zip(bounds[:-1], bounds[1:])]
    # Dark margins outside the coded stripes belong to no stripe (a black stripe inside the code does).
    lit = [i for i, (a, b) in enumerate(runs) if mid[a].any()]
    if len(lit) < 3:
        raise PatternError("pattern image: fewer than three coloured stripes along its middle row")
    runs = runs[lit[0]: lit[-1] + 1]
    widths = np.array([b - a for a, b in runs])
    sw = int(np.median(widths))
    if np.any(widths != sw):
        raise PatternError(f"pattern image: stripe widths {sorted(set(widths.tolist()))} differ; a transition "
                           "pattern has stripes of one width, neighbours of different colours")
    bits = np.array([mid[a] for a, _ in runs])
    return TransitionPattern(w, h, int(runs[0][0]), sw, bits)

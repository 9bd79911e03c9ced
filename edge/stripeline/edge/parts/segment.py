"""Parts in a height map: hysteresis threshold above the belt, gap merging, minimum area, padding.

A part is seeded where it stands clearly above the belt (`threshold_mm`) and grown over connected cells
still above `edge_mm`, so a dome's gently sloping rim counts in its footprint and volume. Parts closer
than `gap_mm` are one part (a part split by a laser-shadow hole stays whole); unseen holes inside a
footprint (laser shadow, dropouts) are filled, and so are unseen cells it brackets along a row or a column
(bracketed_unseen: lost stripes reaching the outline); a seen cell takes the side of its row neighbours where
both disagree with it (row_majority: the rim is continuous across columns).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..laser.scan import HeightMap


@dataclass(frozen=True)
class SegmentParams:
    threshold_mm: float = 1.5
    edge_mm: float = 0.25
    min_area_mm2: float = 30.0
    gap_mm: float = 1.5
    padding_mm: float = 2.0


@dataclass
class Region:
    """One part: its footprint mask inside the padded box rows/cols of the height map."""

    rows: slice
    cols: slice
    mask: np.ndarray  # bool, shape of the box: True on the footprint
    # footprint cells the map gives the belt's height that the outline's continuity took in (row_majority): their
    # height is their seen neighbours' (parts.measure), not the belt level a step's lower side filled them with
    carried: np.ndarray | None = None

    def patch(self, heightmap: HeightMap) -> np.ndarray:
        return heightmap.z[self.rows, self.cols]


def bracketed_unseen(mask: np.ndarray, unseen: np.ndarray) -> np.ndarray:
    """The footprint with the unseen cells it brackets along their row, then along their column.

    A cell no frame saw (NaN) between two footprint cells of its row (across the belt, as a profile runs) or of
    its column (along the belt, frame after frame) is the part's, as a hole the footprint encloses is: nothing
    saw belt there either, and a run of lost stripes on a top (dark, grazing: issue 10's trailing rims) often
    reaches the outline, so the hole is open to the belt beyond it and a 2-D fill leaves it out. A seen cell
    below the footprint's edge (belt seen) is never added: a notch the camera saw stays a notch.
    """
    out = np.asarray(mask, dtype=bool)
    unseen = np.asarray(unseen, dtype=bool)
    for axis in (1, 0):
        n = out.shape[axis]
        if not n:
            break
        # each line's first and last footprint cell (argmax of a bool line: its first True); a line without one
        # brackets nothing (its last is put before its first)
        first = np.argmax(out, axis=axis)
        last = np.where(out.any(axis=axis), n - 1 - np.argmax(np.flip(out, axis), axis=axis), -1)
        at = np.arange(n)
        if axis == 1:
            inside = (at[None, :] >= first[:, None]) & (at[None, :] <= last[:, None])
        else:
            inside = (at[:, None] >= first[None, :]) & (at[:, None] <= last[None, :])
        out = out | (inside & unseen)
    return out


def row_majority(mask: np.ndarray, seen: np.ndarray, low: np.ndarray) -> np.ndarray:
    """The footprint with each seen cell taking the side of the majority of itself and its two row neighbours.

    The map resolves an outline to a column across the profile, and along a column a step's split lies half way
    between a top's last sample and what the next frame's light proved, early or late by up to half a frame's
    sweep on the top (join.step_split); a column whose top stripes were lost (dark, grazing tops: issue 10) ends
    its top early. A rim is continuous across columns: a cell whose row neighbours are both off the footprint is
    a column carried past its neighbours' rim, one whose neighbours are both on it a column stopped short. Only
    cells at the belt's level (`low`, a step's lower side) are taken in; any seen cell may leave.
    """
    votes = mask.astype(np.int8)
    votes[:, 1:] += mask[:, :-1]
    votes[:, :-1] += mask[:, 1:]
    majority = votes >= 2
    return (mask & ~(seen & ~majority)) | (low & majority)


def _dilated_square(mask: np.ndarray, reach: int) -> np.ndarray:
    """ndimage.binary_dilation(mask, structure=np.ones((2 reach + 1,) * 2)) (nothing beyond the edges), as ORs of
    shifted copies along each axis in turn: a square is separable, and this is a tenth of the cost (issue 16)."""
    out = mask.copy()
    for axis in (0, 1):
        src = out.copy()
        n = src.shape[axis]
        for d in range(1, min(reach, n - 1) + 1):
            lo, hi = [slice(None)] * 2, [slice(None)] * 2
            lo[axis], hi[axis] = slice(d, None), slice(None, -d)
            out[tuple(lo)] |= src[tuple(hi)]
            out[tuple(hi)] |= src[tuple(lo)]
    return out


_CROSS = ndimage.generate_binary_structure(2, 1)


def _holes_filled(mask: np.ndarray) -> np.ndarray:
    """ndimage.binary_fill_holes(mask): the background regions (4-connected, as there) that do not reach the box's
    edge are holes, found by one labelling instead of a dilation run to convergence."""
    if not mask.size:
        return mask.copy()
    labels, n = ndimage.label(~mask, structure=_CROSS)
    if n == 0:
        return mask.copy()
    edge = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    open_ = np.zeros(n + 1, dtype=bool)
    open_[edge] = True
    open_[0] = True                                  # the footprint itself
    return mask | ~open_[labels]


def segment(heightmap: HeightMap, params: SegmentParams = SegmentParams()) -> list[Region]:
    """Footprints of the parts, ordered by the row where they start (the order they reached the laser)."""
    z = heightmap.z
    px, py = heightmap.pitch
    seen = np.isfinite(z)
    zz = np.where(seen, z, 0.0)
    seeds = zz > params.threshold_mm
    grown = zz > params.edge_mm
    labels, n = ndimage.label(grown)
    if n == 0:
        return []
    keep = np.zeros(n + 1, dtype=bool)
    keep[np.unique(labels[seeds])] = True
    keep[0] = False
    body = keep[labels]
    # Merge parts closer than the gap: label a dilated copy, then give each body cell its dilated label.
    reach = max(1, int(round(params.gap_mm / 2 / min(px, py))))
    joined = _dilated_square(body, reach)
    groups, n_groups = ndimage.label(joined)
    groups = np.where(body, groups, 0)
    pad_r, pad_c = int(np.ceil(params.padding_mm / py)), int(np.ceil(params.padding_mm / px))
    regions = []
    for index, box in enumerate(ndimage.find_objects(groups), start=1):
        if box is None:
            continue
        r0 = max(box[0].start - pad_r, 0)
        r1 = min(box[0].stop + pad_r, z.shape[0])
        c0 = max(box[1].start - pad_c, 0)
        c1 = min(box[1].stop + pad_c, z.shape[1])
        mask = groups[r0:r1, c0:c1] == index
        seen_box = seen[r0:r1, c0:c1]
        mask = bracketed_unseen(mask, ~seen_box)
        # fill holes: unseen cells (and any dip) enclosed by the footprint belong to it
        mask = _holes_filled(mask)
        low = seen_box & ~grown[r0:r1, c0:c1]
        continuous = row_majority(mask, seen_box, low)
        carried = continuous & ~mask
        mask = continuous
        if mask.sum() * px * py < params.min_area_mm2:
            continue
        regions.append(Region(slice(r0, r1), slice(c0, c1), mask, carried if carried.any() else None))
    regions.sort(key=lambda r: (r.rows.start + np.argmax(r.mask.any(axis=1)), r.cols.start))
    return regions

"""Watertight binary STL meshes of height-map parts, for CAD and viewers (point clouds: stripeline.edge.oneshot.ply)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import ndimage


def heightfield_mesh(heights: np.ndarray, mask: np.ndarray, origin, pitch):
    """Closed triangle mesh (vertices (V, 3), faces (F, 3)) of a part: top surface, walls, flat bottom at z=0.

    Each footprint cell becomes a quad through its four corners (a corner's height is the mean of the
    footprint cells around it), so the mesh covers the footprint exactly and encloses the part's volume.
    heights: (R, C) mm (NaN allowed off the mask); mask: the part's cells; origin: map (x, y) of cell
    [0, 0]'s centre; pitch: (x, y) mm. Faces wind counter-clockwise seen from outside (outward normals).
    """
    mask = np.asarray(mask, dtype=bool)
    z = np.where(mask, np.clip(np.nan_to_num(heights, nan=0.0), 0.0, None), 0.0)
    rows, cols = mask.shape
    # corner (i, j) touches cells (i-1..i, j-1..j)
    zp = np.pad(z, 1)
    mp = np.pad(mask, 1).astype(np.float64)
    total = zp[:-1, :-1] + zp[:-1, 1:] + zp[1:, :-1] + zp[1:, 1:]
    count = mp[:-1, :-1] + mp[:-1, 1:] + mp[1:, :-1] + mp[1:, 1:]
    used = count > 0
    index = -np.ones(used.shape, dtype=np.int64)
    index[used] = np.arange(used.sum())
    ci, cj = np.nonzero(used)
    top = np.column_stack([origin[0] + (cj - 0.5) * pitch[0], origin[1] + (ci - 0.5) * pitch[1],
                           total[used] / count[used]])
    qr, qc = np.nonzero(mask)
    a, b = index[qr, qc], index[qr, qc + 1]
    c, d = index[qr + 1, qc], index[qr + 1, qc + 1]
    faces_top = np.vstack([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    n = len(top)
    bottom = top.copy()
    bottom[:, 2] = 0.0
    faces_bottom = faces_top[:, ::-1] + n
    # boundary edges: used by one top triangle only
    edges = np.vstack([faces_top[:, [0, 1]], faces_top[:, [1, 2]], faces_top[:, [2, 0]]])
    key = np.minimum(edges[:, 0], edges[:, 1]) * n + np.maximum(edges[:, 0], edges[:, 1])
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    boundary = edges[counts[inverse] == 1]
    ea, eb = boundary[:, 0], boundary[:, 1]
    walls = np.vstack([np.column_stack([eb, ea, ea + n]), np.column_stack([eb, ea + n, eb + n])])
    return np.vstack([top, bottom]), np.vstack([faces_top, faces_bottom, walls])


def write_stl(path, vertices: np.ndarray, faces: np.ndarray, name: str = "stripeline part") -> None:
    """Binary STL (mm) of a triangle mesh."""
    tri = vertices[faces].astype(np.float64)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    record = np.zeros(len(faces), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    record["n"] = normal
    record["v"] = tri
    with Path(path).open("wb") as handle:
        handle.write(name.encode("ascii", "replace")[:80].ljust(80, b" "))
        handle.write(np.uint32(len(faces)).tobytes())
        handle.write(record.tobytes())


def read_stl(path):
    """(vertices per triangle (F, 3, 3), normals (F, 3)) of a binary STL (for tests and tools)."""
    data = Path(path).read_bytes()
    count = int(np.frombuffer(data[80:84], "<u4")[0])
    record = np.frombuffer(data[84:84 + 50 * count], dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    return record["v"].astype(np.float64), record["n"].astype(np.float64)


def mesh_volume(triangles: np.ndarray) -> float:
    """Enclosed volume of a closed, outward-wound triangle soup (F, 3, 3) (divergence theorem)."""
    return float(np.einsum("ij,ij->i", triangles[:, 0], np.cross(triangles[:, 1], triangles[:, 2])).sum() / 6.0)


def part_stl(path, patch: np.ndarray, mask: np.ndarray, origin, pitch, stride: int = 2) -> None:
    """STL of one part from its height-map patch; `stride` thins the grid (CAD needs no 0.2 mm facets)."""
    seen = np.isfinite(patch) & mask
    if seen.any() and not seen.all():
        _, (ri, ci) = ndimage.distance_transform_edt(~seen, return_indices=True)
        patch = patch[ri, ci]
    if stride > 1:
        # block means of heights, and a block is on the part if most of its cells are
        r, c = (mask.shape[0] // stride) * stride, (mask.shape[1] // stride) * stride
        shape = (r // stride, stride, c // stride, stride)
        cells = mask[:r, :c].reshape(shape)
        weight = cells.sum(axis=(1, 3))
        heights = np.where(mask, patch, 0.0)[:r, :c].reshape(shape).sum(axis=(1, 3)) / np.maximum(weight, 1)
        mask = weight * 2 > stride * stride
        patch = heights
        origin = (origin[0] + (stride - 1) * pitch[0] / 2, origin[1] + (stride - 1) * pitch[1] / 2)
        pitch = (pitch[0] * stride, pitch[1] * stride)
    vertices, faces = heightfield_mesh(patch, mask, origin, pitch)
    write_stl(path, vertices, faces)

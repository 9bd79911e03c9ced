"""Binary PLY writer and reader for point clouds (x, y, z float32, colour, projector stripe)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                   ("stripe", "<i4")])


def write_ply(path, points, colours=None, stripes=None) -> None:
    """Write points (N, 3) mm with optional RGB (N, 3) uint8 and stripe index (N,) as binary PLY."""
    points = np.asarray(points, float).reshape(-1, 3)
    n = len(points)
    rec = np.zeros(n, _DTYPE)
    rec["x"], rec["y"], rec["z"] = points.T
    if colours is not None:
        c = np.asarray(colours, np.uint8).reshape(-1, 3)
        rec["red"], rec["green"], rec["blue"] = c.T
    rec["stripe"] = -1 if stripes is None else np.asarray(stripes)
    header = ("ply\nformat binary_little_endian 1.0\ncomment stripeline oneshot, units mm\n"
              f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty int stripe\nend_header\n")
    with open(Path(path), "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())


def read_ply(path) -> np.ndarray:
    """Read a PLY written by `write_ply` (structured array with x, y, z, red, green, blue, stripe)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii")
    n = int(next(line.split()[2] for line in header.splitlines() if line.startswith("element vertex")))
    return np.frombuffer(data[end:], _DTYPE, count=n)

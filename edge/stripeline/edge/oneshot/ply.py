"""Binary PLY writer and reader for point clouds: x, y, z float32 mm, optionally colour and projector stripe.

The one PLY format of the station: the one-shot reconstruction writes colour and stripe per point, the
laser replay points alone (stripeline.edge.replay's cloud.ply).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_XYZ = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
_COLOUR = [("red", "u1"), ("green", "u1"), ("blue", "u1")]
_STRIPE = [("stripe", "<i4")]
_PLY_TYPES = {"<f4": "float", "u1": "uchar", "<i4": "int"}


def write_ply(path, points, colours=None, stripes=None, comment: str = "stripeline point cloud, units mm") -> None:
    """Write points (N, 3) mm, with RGB (N, 3) uint8 and stripe index (N,) if given, as binary PLY."""
    points = np.asarray(points, float).reshape(-1, 3)
    fields = _XYZ + (_COLOUR if colours is not None else []) + (_STRIPE if stripes is not None else [])
    rec = np.zeros(len(points), np.dtype(fields))
    rec["x"], rec["y"], rec["z"] = points.T
    if colours is not None:
        rec["red"], rec["green"], rec["blue"] = np.asarray(colours, np.uint8).reshape(-1, 3).T
    if stripes is not None:
        rec["stripe"] = np.asarray(stripes)
    header = (f"ply\nformat binary_little_endian 1.0\ncomment {comment}\nelement vertex {len(points)}\n"
              + "".join(f"property {_PLY_TYPES[kind]} {name}\n" for name, kind in fields) + "end_header\n")
    with open(Path(path), "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())


def read_ply(path) -> np.ndarray:
    """Read a PLY written by `write_ply`: a structured array with x, y, z and whichever of red, green, blue, stripe it has."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    n = int(next(line.split()[2] for line in lines if line.startswith("element vertex")))
    kinds = {ply: kind for kind, ply in _PLY_TYPES.items()}
    fields = [(name, kinds[ply]) for _, ply, name in (line.split() for line in lines if line.startswith("property "))]
    return np.frombuffer(data[end:], np.dtype(fields), count=n)

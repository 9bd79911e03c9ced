"""Height maps as PNG pictures in pure Python (zlib + struct): the viridis scale, unseen cells grey."""

from __future__ import annotations

import math
import struct
import zlib
from array import array

# viridis, 256 RGB entries (as OpenCV's COLORMAP_VIRIDIS draws it, so the page looks as it always did)
VIRIDIS = bytes.fromhex(
    "44015444025645045745055946075a46085c460a5d460b5e470d60470e61471063471164471365481467481668481769"
    "48186a481a6c481b6d481c6e481d6f481f70482071482173482374482475482576482677482878482979472a7a472c7a"
    "472d7b472e7c472f7d46307e46327e46337f463480453581453781453882443983443a83443b84433d84433e85423f85"
    "4240864241864142874144874045884046883f47883f48893e49893e4a893e4c8a3d4d8a3d4e8a3c4f8a3c508b3b518b"
    "3b528b3a538b3a548c39558c39568c38588c38598c375a8c375b8d365c8d365d8d355e8d355f8d34608d34618d33628d"
    "33638d32648e32658e31668e31678e31688e30698e306a8e2f6b8e2f6c8e2e6d8e2e6e8e2e6f8e2d708e2d718e2c718e"
    "2c728e2c738e2b748e2b758e2a768e2a778e2a788e29798e297a8e297b8e287c8e287d8e277e8e277f8e27808e26818e"
    "26828e26828e25838e25848e25858e24868e24878e23888e23898e238a8d228b8d228c8d228d8d218e8d218f8d21908d"
    "21918c20928c20928c20938c1f948c1f958b1f968b1f978b1f988b1f998a1f9a8a1e9b8a1e9c891e9d891f9e891f9f88"
    "1fa0881fa1881fa1871fa28720a38620a48621a58521a68522a78522a88423a98324aa8325ab8225ac8226ad8127ad81"
    "28ae8029af7f2ab07f2cb17e2db27d2eb37c2fb47c31b57b32b67a34b67935b77937b87838b9773aba763bbb753dbc74"
    "3fbc7340bd7242be7144bf7046c06f48c16e4ac16d4cc26c4ec36b50c46a52c56954c56856c66758c7655ac8645cc863"
    "5ec96260ca6063cb5f65cb5e67cc5c69cd5b6ccd5a6ece5870cf5773d05675d05477d1537ad1517cd2507fd34e81d34d"
    "84d44b86d54989d5488bd6468ed64590d74393d74195d84098d83e9bd93c9dd93ba0da39a2da37a5db36a8db34aadc32"
    "addc30b0dd2fb2dd2db5de2bb8de29bade28bddf26c0df25c2df23c5e021c8e020cae11fcde11dd0e11cd2e21bd5e21a"
    "d8e219dae319dde318dfe318e2e418e5e419e7e419eae51aece51befe51cf1e51df4e61ef6e620f8e621fbe723fde725")
PIXELS = [VIRIDIS[3 * i:3 * i + 3] for i in range(256)]
UNSEEN = bytes((64, 64, 64))


def png(width: int, height: int, rows) -> bytes:
    """An 8-bit RGB PNG from `height` rows of width*3 bytes each."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    raw = b"".join(b"\x00" + row for row in rows)  # filter type 0 (none) on every scanline
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")


# The height map's colour scale, one for every part of a station: belt (0 mm) to its recipe's max_height_mm limit,
# from the station's `config` reply (`limits`); until that comes, or when the recipe sets no such bound, the default
# recipe's (edge/parts/default_recipe.toml, 60 mm; its classes bound no height): `host web` builds
# HostModel(scale_mm=...) with it.
SCALE_MM = (0.0, 60.0)


def recipe_scale(limits: dict | None, default: tuple[float, float] = SCALE_MM) -> tuple[float, float]:
    """The colour scale for a station with these recipe limits ({name: [min, max]}, checked): belt to the
    max_height_mm limit's max when it is a height above the belt, else `default`."""
    top = (limits or {}).get("max_height_mm", [None, None])[1]
    if isinstance(top, (int, float)) and math.isfinite(top) and top > default[0]:
        return (default[0], float(top))
    return default


def finite_range(cells: array) -> tuple[float, float]:
    """The lowest and highest seen (finite) height, the colour scale's ends; (0, 0) when none is seen."""
    seen = [v for v in cells if math.isfinite(v)]
    return (min(seen), max(seen)) if seen else (0.0, 0.0)


def _nearest(n_out: int, n_in: int, scale: float) -> list[int]:
    """The source index of each output index at `scale`, as OpenCV's nearest-neighbour resize takes it."""
    inv = 1.0 / scale
    return [min(math.floor(i * inv), n_in - 1) for i in range(n_out)]


def heightmap_png(cells: array, rows: int, cols: int, lo: float, hi: float, max_side: int = 480) -> bytes:
    """Height map (row-major mm, NaN unseen) -> PNG with the viridis scale between lo and hi; unseen cells grey.

    Resampled (nearest, so small patches keep visible cells) to `max_side` on its longer side: the work per
    picture is bounded whatever size of map a station sends.
    """
    span = max(hi - lo, 1e-6)
    scale = max_side / max(rows, cols)
    out_w, out_h = max(1, round(cols * scale)), max(1, round(rows * scale))
    col_of = _nearest(out_w, cols, scale)
    lines: list[bytes] = []
    last_row, line = -1, b""
    for r in _nearest(out_h, rows, scale):
        if r != last_row:  # consecutive output rows from one cell row share their bytes
            src = cells[r * cols:(r + 1) * cols]
            pixel = [PIXELS[int(min(max((v - lo) / span * 255.0, 0.0), 255.0))] if math.isfinite(v) else UNSEEN
                     for v in src]
            line, last_row = b"".join([pixel[c] for c in col_of]), r
        lines.append(line)
    return png(out_w, out_h, lines)


def colorscale_png(height: int = 256, width: int = 24) -> bytes:
    """The colour scale beside the map: highest at the top."""
    step = 255.0 / max(height - 1, 1)
    return png(width, height, [PIXELS[int(255.0 - i * step)] * width for i in range(height)])


def surface(cells: array, rows: int, cols: int, pitch_mm=None, max_side: int = 96) -> dict:
    """A height map as the 3-D view draws it: at most `max_side` cells a side (every k-th cell: the work and the
    page's mesh are bounded whatever a station sends), heights in mm with None unseen, and the cell pitch (mm)."""
    step = max(1, math.ceil(max(rows, cols) / max_side))
    px, py = (pitch_mm if pitch_mm else (1.0, 1.0))
    z = []
    for r in range(0, rows, step):
        line = cells[r * cols:(r + 1) * cols:step]
        z.extend(round(v, 3) if math.isfinite(v) else None for v in line)
    out_rows, out_cols = len(range(0, rows, step)), len(range(0, cols, step))
    return {"rows": out_rows, "cols": out_cols, "pitch_mm": [px * step, py * step], "z": z}

"""The live sensor view's payload on `stripeline/<station>/frame`: a small PNG of the camera frame, its stripe and profile (checked)."""

from __future__ import annotations

import struct

from .payloads import (ADVICE, COUNT, HEIGHT, MAX_MESSAGE_BYTES, UNIX_T, Field, Integer, ListOf, Number, Pair,
                       PayloadError, Schema, Text, _json)

MAX_FRAME_WIDTH = 320                   # the edge downscales to this width at most (a view, not a measurement)
MAX_FRAME_SIDE = 1024                   # what a receiver takes on either side of the picture
MAX_SOURCE_SIDE = 16384                 # the camera's own frame
MAX_FRAME_BYTES = 512 * 1024            # one PNG (a 320 x 240 grey frame is ~30-80 KiB)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

FRAME_ATTACHMENT = Schema("frame attachment", (
    Field("t", UNIX_T, required=True),
    Field("encoder", COUNT, required=True),
    Field("shape", Pair(Integer(1, MAX_FRAME_SIDE)), required=True),          # [rows, cols] of the PNG
    Field("format", Text(choices=("png",)), required=True),
    Field("source_shape", Pair(Integer(1, MAX_SOURCE_SIDE))),                 # [rows, cols] of the camera frame
    # the extracted stripe: its row (PNG pixels) at each column where a peak was found
    Field("stripe_x", ListOf(Number(0.0, MAX_FRAME_SIDE), max_len=MAX_FRAME_SIDE)),
    Field("stripe_y", ListOf(Number(0.0, MAX_FRAME_SIDE), max_len=MAX_FRAME_SIDE)),
    # the frame's profile in the map frame (mm): across the belt, and height above it (seen points only)
    Field("profile_x_mm", ListOf(HEIGHT, max_len=MAX_FRAME_SIDE)),
    Field("profile_z_mm", ListOf(HEIGHT, max_len=MAX_FRAME_SIDE)),
))


def parse_frame_attachment(data: bytes | str) -> dict:
    """The JSON attachment of a `frame` sample -> its dict, checked (paired lists of equal length)."""
    meta = FRAME_ATTACHMENT.check(_json(data, FRAME_ATTACHMENT.what, MAX_MESSAGE_BYTES))
    for a, b in (("stripe_x", "stripe_y"), ("profile_x_mm", "profile_z_mm")):
        if len(meta.get(a, ())) != len(meta.get(b, ())):
            raise PayloadError(f"{FRAME_ATTACHMENT.what}: fields {a!r} and {b!r} must be lists of the same length, "
                               f"got {len(meta.get(a, ()))} and {len(meta.get(b, ()))}; {ADVICE}", b)
    return meta


def check_frame_png(meta: dict, payload: bytes) -> bytes:
    """A `frame` payload -> the PNG bytes, after checking it is a PNG of the attachment's shape and bounded size."""
    if len(payload) > MAX_FRAME_BYTES:
        raise PayloadError(f"frame payload is {len(payload)} bytes, over the {MAX_FRAME_BYTES} a receiver takes; "
                           f"{ADVICE}")
    # signature, then the IHDR chunk: length 13, b"IHDR", width, height (big-endian)
    if len(payload) < 24 or payload[:8] != PNG_SIGNATURE or payload[12:16] != b"IHDR":
        raise PayloadError(f"frame payload is not a PNG picture; {ADVICE}", "format")
    width, height = struct.unpack(">II", payload[16:24])
    if [height, width] != list(meta["shape"]):
        raise PayloadError(f"frame payload is a {width} x {height} PNG but field 'shape' says "
                           f"{meta['shape'][1]} x {meta['shape'][0]} (width x height); {ADVICE}", "shape")
    return bytes(payload)

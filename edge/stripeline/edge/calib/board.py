"""Calibration boards: parsing the --board spec, their corner coordinates in mm and their printed image."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import StripelineError


class BoardError(StripelineError):
    """A --board spec is malformed or names an unknown dictionary."""


# A printable target: squares from a tenth of a millimetre to a metre, at most this many a side
# (the detector and the board image are sized by it).
MIN_SQUARE_MM, MAX_SQUARE_MM = 0.1, 1000.0
MAX_BOARD_SIDE = 200

# A board shown by the projector (`calibrate procam`), in projector pixels.
PROJECTED_HELP = ("COLSxROWS:SQUARE_PX[:X0,Y0] (inner corners, square side in projector pixels, top-left pixel of "
                  "the board's first square; a view may give its own X0:Y0), e.g. 6x4:40:372,284")

SPEC_HELP = ("'chessboard:COLSxROWS:SQUARE_MM' (inner corners, as OpenCV's pattern size, e.g. chessboard:9x6:25) or "
             "'charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT' (squares, e.g. charuco:5x7:40:20:DICT_6X6_250)")


@dataclass(frozen=True)
class Board:
    """A planar target; its corners lie at z = 0 in board coordinates (mm), x along columns, y along rows."""

    kind: str  # "chessboard" or "charuco"
    cols: int  # chessboard: inner corners across; charuco: squares across
    rows: int
    square_mm: float
    marker_mm: float = 0.0
    dictionary: str = ""

    @classmethod
    def parse(cls, spec: str) -> "Board":
        parts = spec.strip().split(":")
        kind = parts[0].lower()
        if kind not in ("chessboard", "charuco"):
            raise BoardError(f"board {spec!r}: unknown kind {parts[0]!r}; use {SPEC_HELP}")
        want = 3 if kind == "chessboard" else 5
        if len(parts) != want:
            raise BoardError(f"board {spec!r}: expected {want} ':'-separated fields; use {SPEC_HELP}")
        try:
            cols, rows = (int(v) for v in parts[1].lower().split("x"))
            square = float(parts[2])
            marker = float(parts[3]) if kind == "charuco" else 0.0
        except ValueError:
            raise BoardError(f"board {spec!r}: size must be COLSxROWS (whole numbers) and lengths numbers in mm; "
                             f"use {SPEC_HELP}") from None
        if kind == "chessboard" and (cols < 2 or rows < 2):
            raise BoardError(f"board {spec!r}: a chessboard needs at least 2x2 inner corners")
        if kind == "charuco" and (cols < 3 or rows < 3):
            raise BoardError(f"board {spec!r}: a ChArUco board needs at least 3x3 squares")
        if not (MIN_SQUARE_MM <= square <= MAX_SQUARE_MM) or (kind == "charuco" and not 0 < marker < square):
            raise BoardError(f"board {spec!r}: the square must be {MIN_SQUARE_MM:g}..{MAX_SQUARE_MM:g} mm (a finite "
                             f"number) and a marker smaller than its square")
        if max(cols, rows) > MAX_BOARD_SIDE:
            raise BoardError(f"board {spec!r}: at most {MAX_BOARD_SIDE} corners or squares a side; a board of "
                             f"{cols}x{rows} is no printable target")
        dictionary = ""
        if kind == "charuco":
            dictionary = parts[4].upper()
            if not dictionary.startswith("DICT_") or not hasattr(cv2.aruco, dictionary):
                raise BoardError(f"board {spec!r}: unknown ArUco dictionary {parts[4]!r} (e.g. DICT_6X6_250, DICT_4X4_50)")
        return cls(kind, cols, rows, square, marker, dictionary)

    @property
    def spec(self) -> str:
        if self.kind == "chessboard":
            return f"chessboard:{self.cols}x{self.rows}:{self.square_mm:g}"
        return f"charuco:{self.cols}x{self.rows}:{self.square_mm:g}:{self.marker_mm:g}:{self.dictionary}"

    @property
    def corner_count(self) -> int:
        if self.kind == "chessboard":
            return self.cols * self.rows
        return (self.cols - 1) * (self.rows - 1)

    def object_points(self) -> np.ndarray:
        """All corners (N, 3) in mm, in the order detection reports them (charuco: by corner id)."""
        if self.kind == "chessboard":
            u, v = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
            # OpenCV reports chessboard corners row by row starting at the first inner corner.
            pts = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)]) * [self.square_mm, self.square_mm, 1]
            return (pts + [self.square_mm, self.square_mm, 0]).astype(np.float64)
        return self.cv_board().getChessboardCorners().astype(np.float64)

    @property
    def size_mm(self) -> tuple[float, float]:
        """Printed size of the squared area (chessboard: one square beyond the outer inner corners)."""
        if self.kind == "chessboard":
            return ((self.cols + 1) * self.square_mm, (self.rows + 1) * self.square_mm)
        return (self.cols * self.square_mm, self.rows * self.square_mm)

    def cv_board(self):
        if self.kind != "charuco":
            raise BoardError("only ChArUco boards have an OpenCV board object")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_mm, self.marker_mm, dictionary)

    def image(self, px_per_mm: float, margin_mm: float = 0.0) -> np.ndarray:
        """The printed board as a greyscale image; pixel (i, j) centre is board point ((j+0.5)/s - margin, ...)."""
        width_mm, height_mm = self.size_mm
        w = int(round((width_mm + 2 * margin_mm) * px_per_mm))
        h = int(round((height_mm + 2 * margin_mm) * px_per_mm))
        m = int(round(margin_mm * px_per_mm))
        inner_w, inner_h = w - 2 * m, h - 2 * m
        if self.kind == "charuco":
            body = self.cv_board().generateImage((inner_w, inner_h), marginSize=0, borderBits=1)
        else:
            # Square (0, 0) in the top-left corner is black, as OpenCV's own pattern image.
            y, x = np.mgrid[0:inner_h, 0:inner_w]
            sq = self.square_mm * px_per_mm
            body = np.where(((x // sq).astype(int) + (y // sq).astype(int)) % 2 == 0, 0, 255).astype(np.uint8)
        out = np.full((h, w), 255, np.uint8)
        out[m:m + inner_h, m:m + inner_w] = body
        return out

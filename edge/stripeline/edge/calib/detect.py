"""Finding a calibration board in an image: sub-pixel corners, or the reason the view cannot be used."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import StripelineError
from .board import Board

# Edge spread (Gaussian sigma, px) above which corners are too soft to locate reliably.
MAX_BLUR_PX = 2.5
MIN_CHARUCO_CORNERS = 8


class ImageError(StripelineError):
    """An image file is missing or cannot be decoded."""


@dataclass
class Detection:
    """The board in one view: corners found (image and board coordinates) or why not."""

    name: str
    image_size: tuple[int, int]
    image_points: np.ndarray | None = None  # (N, 2) float64 pixels
    object_points: np.ndarray | None = None  # (N, 3) float64 mm, z = 0
    ids: np.ndarray | None = None  # corner ids (index into Board.object_points)
    reason: str = ""
    blur_px: float = float("nan")
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.image_points is not None and not self.reason

    def reject(self, reason: str) -> None:
        self.reason = reason


def load_image(path) -> np.ndarray:
    """An image as stored (grey or BGR uint8); a clear error if it is missing or not an image."""
    path = Path(path)
    if not path.is_file():
        raise ImageError(f"{path}: image not found")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageError(f"{path}: not an image OpenCV can read (PNG, JPEG, TIFF, ...)")
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)  # corner detection works on 8 bits; keeps the upper bits
    if image.ndim == 3 and image.shape[2] == 4:
        image = image[:, :, :3]
    return image


def to_grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def edge_blur_px(grey: np.ndarray, points: np.ndarray | None = None) -> float:
    """Gaussian sigma of the edges in the board area: contrast / (sqrt(2 pi) * steepest gradient).

    A step of height C blurred by a Gaussian of sigma s has peak slope C / (sqrt(2 pi) s), so the
    ratio measures the blur in pixels independently of exposure and print contrast.
    """
    img = grey.astype(np.float32)
    if points is not None and len(points) >= 3:
        hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2)
        x0, y0 = np.floor(hull.min(axis=0)).astype(int)
        x1, y1 = np.ceil(hull.max(axis=0)).astype(int)
        h, w = img.shape
        img = img[max(y0, 0):min(y1 + 1, h), max(x0, 0):min(x1 + 1, w)]
    if img.size < 16:
        return float("inf")
    # Scharr gives the gradient with little smoothing of its own; /32 normalises it to DN per pixel.
    gx = cv2.Scharr(img, cv2.CV_32F, 1, 0) / 32.0
    gy = cv2.Scharr(img, cv2.CV_32F, 0, 1) / 32.0
    slope = float(np.percentile(np.hypot(gx, gy), 99.5))
    contrast = float(np.percentile(img, 97) - np.percentile(img, 3))
    if slope <= 0:
        return float("inf")
    return contrast / (math.sqrt(2 * math.pi) * slope)


def detect(image: np.ndarray, board: Board, name: str = "image") -> Detection:
    """Corners of `board` in `image`, refined to sub-pixel; on failure `reason` says why."""
    grey = to_grey(image)
    h, w = grey.shape
    det = Detection(name, (w, h))
    if board.kind == "chessboard":
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        found, corners = cv2.findChessboardCorners(grey, (board.cols, board.rows), flags=flags)
        if found:
            # 11x11 window as OpenCV's calibration sample (the published reference used it).
            corners = cv2.cornerSubPix(grey, corners, (11, 11), (-1, -1),
                                       (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
            det.image_points = corners.reshape(-1, 2).astype(np.float64)
            det.ids = np.arange(board.corner_count)
    else:
        detector = cv2.aruco.CharucoDetector(board.cv_board())
        corners, ids, marker_corners, _ = detector.detectBoard(grey)
        det.extra["markers"] = 0 if marker_corners is None else len(marker_corners)
        if ids is not None and len(ids) >= MIN_CHARUCO_CORNERS:
            det.image_points = corners.reshape(-1, 2).astype(np.float64)
            det.ids = ids.ravel().astype(int)
        elif ids is not None:
            det.blur_px = edge_blur_px(grey)
            det.reject(f"only {len(ids)} of {board.corner_count} ChArUco corners found (need {MIN_CHARUCO_CORNERS})"
                       + _blur_hint(det.blur_px))
            return det
    if det.image_points is None:
        det.blur_px = edge_blur_px(grey)
        if det.blur_px > MAX_BLUR_PX:
            det.reject(f"blur: edges spread over sigma {det.blur_px:.1f} px (limit {MAX_BLUR_PX}); refocus or "
                       f"shorten the exposure")
        else:
            real = chessboard_size(grey) if board.kind == "chessboard" else None
            real = None if real is None else _oriented(real, board)
            if real is not None and sorted(real) != sorted((board.cols, board.rows)):
                det.extra["board_found"] = real
                det.reject(f"wrong board size: the chessboard in view has {real[0]}x{real[1]} inner corners, not "
                           f"{board.cols}x{board.rows} as the spec says; give --board "
                           f"{_spec_with(board, real)}")
            else:
                det.reject(f"board not found: no complete {board.spec} in view" + _hint(board, det))
        return det
    det.object_points = board.object_points()[det.ids]
    det.blur_px = edge_blur_px(grey, det.image_points)
    if det.blur_px > MAX_BLUR_PX:
        det.reject(f"blur: edges spread over sigma {det.blur_px:.1f} px (limit {MAX_BLUR_PX}); corners would be "
                   f"imprecise; refocus or shorten the exposure")
    return det


def chessboard_size(grey: np.ndarray) -> tuple[int, int] | None:
    """The inner corners (cols, rows) of the whole chessboard in view, whatever the spec says, or None.
    OpenCV's sector-based detector with CALIB_CB_LARGER grows a 3x3 seed to the whole board (~0.15 s)."""
    try:
        found, _, meta = cv2.findChessboardCornersSBWithMeta(grey, (3, 3), flags=cv2.CALIB_CB_LARGER)
    except cv2.error:
        return None
    if not found or meta is None or min(meta.shape[:2]) < 3 or tuple(meta.shape[:2]) == (3, 3):
        return None     # (the seed alone: the board was not grown, its size is unknown)
    a, b = (int(v) for v in meta.shape[:2])
    return a, b


def _oriented(size: tuple[int, int], board: Board) -> tuple[int, int]:
    """`size` in the spec's orientation (the detector may see the board turned by 90 degrees)."""
    a, b = size
    return (max(a, b), min(a, b)) if board.cols >= board.rows else (min(a, b), max(a, b))


def _spec_with(board: Board, size: tuple[int, int]) -> str:
    return f"chessboard:{size[0]}x{size[1]}:{board.square_mm:g}"


def check_board_size(grey: np.ndarray, board: Board, name: str) -> None:
    """Refuse a chessboard spec smaller than the board in view: OpenCV may then find a part of the board and
    the calibration would be silently wrong (the corners numbered from the wrong origin)."""
    if board.kind != "chessboard":
        return
    real = chessboard_size(grey)
    real = None if real is None else _oriented(real, board)
    if real is not None and sorted(real) != sorted((board.cols, board.rows)) and real[0] * real[1] > board.corner_count:
        raise BoardSizeError(f"{name}: wrong board size: the chessboard in view has {real[0]}x{real[1]} inner "
                             f"corners, more than the {board.cols}x{board.rows} the spec says; give --board "
                             f"{_spec_with(board, real)} (count the INNER corners: squares across - 1)")


class BoardSizeError(StripelineError):
    """The --board spec's corner counts are not the board's in the images."""


def _blur_hint(blur: float) -> str:
    return f"; the image is blurred (edge sigma {blur:.1f} px)" if blur > MAX_BLUR_PX else ""


def _hint(board: Board, det: Detection) -> str:
    if board.kind == "chessboard":
        return (" (the whole board must be visible; check the spec counts INNER corners, e.g. 9x6 for a 10x7-square "
                "board)")
    return f" ({det.extra.get('markers', 0)} markers seen; check the dictionary and square/marker sizes)"


def load_and_detect(paths, board: Board, progress=None) -> list[Detection]:
    """Detect the board in every image; all images must share one size."""
    detections = []
    size = None
    for i, path in enumerate(paths):
        if progress:
            progress(f"detecting {board.kind} in {Path(path).name} ({i + 1}/{len(paths)})")
        image = load_image(path)
        det = detect(image, board, name=Path(path).name)
        if det.ok and not any(d.ok for d in detections):
            check_board_size(to_grey(image), board, Path(path).name)     # once: the first view found
        if size is None:
            size = det.image_size
        elif det.image_size != size:
            raise ImageError(f"{path}: image is {det.image_size[0]}x{det.image_size[1]} but the first one is "
                             f"{size[0]}x{size[1]}; calibrate each camera and resolution separately")
        detections.append(det)
    found = [tuple(d.extra["board_found"]) for d in detections if "board_found" in d.extra]
    if found and not any(d.ok for d in detections):
        # every view says the same: one message, not one per view
        size = max(set(found), key=found.count)
        raise BoardSizeError(f"wrong board size: the chessboard in {len(found)} of {len(detections)} images has "
                             f"{size[0]}x{size[1]} inner corners, not {board.cols}x{board.rows} as --board says; "
                             f"give --board {_spec_with(board, size)} (count the INNER corners: squares across - 1)")
    return detections

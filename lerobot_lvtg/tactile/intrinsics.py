"""Fisheye intrinsics from checkerboard images (`cv2.fisheye`, the model of the paper's equation).

The paper uses about 20 images of a "7x10" board of 15 mm squares. Here `CheckerboardSpec` says what the
two numbers count: by default **squares** (`counts="squares"`), so a 7x10-square board has 6x9 inner
corners, which is what OpenCV detects; set `counts="inner_corners"` if your numbers are inner corners.
Corners are refined to sub-pixel accuracy (`cv2.cornerSubPix`); images where the board is not found are
reported by name, never silently dropped, and too few usable views is an error.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from lerobot_lvtg.tactile.calibration import CalibrationError


@dataclass
class CheckerboardSpec:
    """The calibration board.

    Args:
        rows: Count along the board's short side (squares or inner corners, see `counts`).
        columns: Count along the board's long side.
        counts: "squares" (a 7x10-square board has 6x9 inner corners) or "inner_corners".
        square_size_mm: Side of one square; sets the unit of the extrinsics only (K and D are unitless).
    """

    rows: int = 7
    columns: int = 10
    counts: str = "squares"
    square_size_mm: float = 15.0

    def __post_init__(self) -> None:
        if self.counts not in ("squares", "inner_corners"):
            raise CalibrationError(
                f"`board.counts` must be 'squares' or 'inner_corners', got {self.counts!r}"
            )
        if self.square_size_mm <= 0:
            raise CalibrationError(f"`board.square_size_mm` must be positive, got {self.square_size_mm}")
        inner_cols, inner_rows = self.pattern_size
        if inner_cols < 2 or inner_rows < 2:
            raise CalibrationError(
                f"`board` needs at least 2x2 inner corners, got {inner_rows}x{inner_cols} "
                f"from rows={self.rows}, columns={self.columns}, counts={self.counts!r}"
            )

    @property
    def pattern_size(self) -> tuple[int, int]:
        """Inner corners (per row, per column), OpenCV's `patternSize`."""
        offset = 1 if self.counts == "squares" else 0
        return self.columns - offset, self.rows - offset

    def object_points(self) -> np.ndarray:
        """Board coordinates of the inner corners in OpenCV's detection order, float64 (N, 1, 3), mm."""
        cols, rows = self.pattern_size
        grid = np.zeros((rows * cols, 1, 3), np.float64)
        grid[:, 0, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * self.square_size_mm
        return grid


def find_board_corners(
    image: np.ndarray, board: CheckerboardSpec, subpix_window: int = 5
) -> np.ndarray | None:
    """Sub-pixel inner corners of the board in an RGB or grey uint8 image, float32 (N, 1, 2), or None."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(grey, board.pattern_size, flags=flags)
    if not found:
        # The sector-based detector copes better with strong distortion and blur.
        found, corners = cv2.findChessboardCornersSB(grey, board.pattern_size, flags=cv2.CALIB_CB_EXHAUSTIVE)
        if not found:
            return None
        return corners.astype(np.float32).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    return cv2.cornerSubPix(grey, corners, (subpix_window, subpix_window), (-1, -1), criteria)


@dataclass
class FisheyeIntrinsics:
    """Result of `calibrate_fisheye`.

    Attributes:
        camera_matrix: K (3, 3).
        dist_coeffs: (k1, k2, k3, k4).
        image_size: (width, height).
        rms: RMS reprojection error over all corners, px (Euclidean distance per corner).
        used: Names of the images whose board was detected and used.
        rejected: Names of the images where the board was not found.
        per_view_rms: RMS reprojection error of each used view, px.
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]
    rms: float
    used: list[str] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)
    per_view_rms: list[float] = field(default_factory=list)


def calibrate_fisheye(
    images: Iterable[tuple[str, np.ndarray]],
    board: CheckerboardSpec | None = None,
    min_views: int = 5,
    subpix_window: int = 5,
    progress: Callable[[int, str, bool], None] | None = None,
) -> FisheyeIntrinsics:
    """Estimate fisheye K and D from named checkerboard images (all of one size).

    Args:
        images: (name, uint8 RGB or grey image) pairs, e.g. from a folder.
        board: The board; the paper's 7x10 squares of 15 mm by default.
        min_views: Fewest usable views accepted.
        subpix_window: Half size of the `cornerSubPix` search window, px (keep below half a square).
        progress: Called as progress(index, name, found) after each image.

    Raises:
        CalibrationError: Images of different sizes, or fewer than `min_views` images show the board.
    """
    board = board or CheckerboardSpec()
    object_points, image_points, used, rejected = [], [], [], []
    image_size = None
    template = board.object_points()
    for i, (name, image) in enumerate(images):
        size = (image.shape[1], image.shape[0])
        if image_size is None:
            image_size = size
        elif size != image_size:
            raise CalibrationError(
                f"image {name} is {size[0]}x{size[1]}, the others are {image_size[0]}x{image_size[1]}"
            )
        corners = find_board_corners(image, board, subpix_window)
        if corners is None:
            rejected.append(name)
        else:
            used.append(name)
            object_points.append(template.reshape(1, -1, 3))
            image_points.append(corners.reshape(1, -1, 2).astype(np.float64))
        if progress is not None:
            progress(i, name, corners is not None)
    if len(used) < min_views:
        raise CalibrationError(
            f"only {len(used)} of {len(used) + len(rejected)} images show the {board.pattern_size[0]}x"
            f"{board.pattern_size[1]}-inner-corner board (need at least {min_views}); not found in: {rejected}"
        )
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)
    k = np.zeros((3, 3))
    d = np.zeros((4, 1))
    try:
        _, k, d, rvecs, tvecs = cv2.fisheye.calibrate(
            object_points, image_points, image_size, k, d, flags=flags, criteria=criteria
        )
    except cv2.error as e:
        raise CalibrationError(f"fisheye calibration did not converge on {len(used)} views: {e}") from e
    errors = []
    for obj, img, rvec, tvec in zip(object_points, image_points, rvecs, tvecs, strict=True):
        projected, _ = cv2.fisheye.projectPoints(obj, rvec, tvec, k, d)
        errors.append(np.linalg.norm(projected.reshape(-1, 2) - img.reshape(-1, 2), axis=1))
    all_errors = np.concatenate(errors)
    return FisheyeIntrinsics(
        camera_matrix=k,
        dist_coeffs=d.reshape(4),
        image_size=image_size,
        rms=float(np.sqrt(np.mean(all_errors**2))),
        used=used,
        rejected=rejected,
        per_view_rms=[float(np.sqrt(np.mean(e**2))) for e in errors],
    )

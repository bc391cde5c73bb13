"""Fused rectification: fisheye undistortion and the ROI warp as ONE fixed-point `cv2.remap` table.

The paper applies two warps per frame: fisheye undistortion (the remap table of `cv2.fisheye`) and the
ROI affine transform A (x', y', 1)^T = A (x, y, 1)^T. Both are pure coordinate maps, so they compose:
for every pixel of the rectified patch we go back through A^-1 (or the inverse homography) to the
undistorted frame, then through the fisheye model (`cv2.fisheye.distortPoints`, with the undistorted
camera matrix equal to K) to the raw frame. The composed table is computed once, converted to OpenCV's
fixed-point `CV_16SC2` format, and each frame then costs a single bilinear `cv2.remap` of the patch size
(one interpolation instead of two, so it is also slightly sharper than the two-step path).
"""

from __future__ import annotations

import cv2
import numpy as np

from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration, roi_target_corners


def fit_affine(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares affine map A (2, 3) with dst ~ A [src; 1], and the RMS residual in dst pixels.

    Four point pairs over-determine the six affine parameters; the residual says how far the selected
    gel corners are from a parallelogram (a large one suggests the perspective warp).
    """
    src = np.asarray(src, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(dst, dtype=np.float64).reshape(-1, 2)
    if len(src) < 3 or src.shape != dst.shape:
        raise ValueError(f"fit_affine needs >= 3 matching point pairs, got {src.shape} and {dst.shape}")
    design = np.hstack([src, np.ones((len(src), 1))])  # (N, 3)
    solution, *_ = np.linalg.lstsq(design, dst, rcond=None)  # (3, 2)
    affine = solution.T
    residual = design @ solution - dst
    return affine, float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


def roi_transform(calibration: TactileCalibration) -> tuple[np.ndarray, float]:
    """The 3x3 map from undistorted-frame pixels to rectified-patch pixels, and its corner residual (px).

    "affine": the paper's A fitted by least squares to the four corners (last row 0, 0, 1);
    "perspective": the exact homography through the four corners (residual 0).
    """
    target = roi_target_corners(calibration.roi_size)
    if calibration.roi_warp == "perspective":
        matrix = cv2.getPerspectiveTransform(
            calibration.roi_corners.astype(np.float32), target.astype(np.float32)
        ).astype(np.float64)
        projected = cv2.perspectiveTransform(calibration.roi_corners.reshape(-1, 1, 2), matrix).reshape(-1, 2)
        residual = float(np.sqrt(np.mean(np.sum((projected - target) ** 2, axis=1))))
        return matrix, residual
    affine, residual = fit_affine(calibration.roi_corners, target)
    return np.vstack([affine, [0.0, 0.0, 1.0]]), residual


def undistorted_to_raw(points: np.ndarray, calibration: TactileCalibration) -> np.ndarray:
    """Map undistorted-frame pixel coordinates (N, 2) to raw (distorted) frame coordinates (N, 2)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if calibration.distortion_model == "none":
        return points.copy()
    k = calibration.camera_matrix
    normalized = (points - k[:2, 2]) @ np.linalg.inv(k[:2, :2]).T
    raw = cv2.fisheye.distortPoints(normalized.reshape(-1, 1, 2), k, calibration.dist_coeffs.reshape(4, 1))
    return raw.reshape(-1, 2)


def raw_to_undistorted(points: np.ndarray, calibration: TactileCalibration) -> np.ndarray:
    """Map raw (distorted) frame pixel coordinates (N, 2) to undistorted-frame pixels (N, 2)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
    if calibration.distortion_model == "none":
        return points.reshape(-1, 2).copy()
    k = calibration.camera_matrix
    out = cv2.fisheye.undistortPoints(points, k, calibration.dist_coeffs.reshape(4, 1), P=k)
    return out.reshape(-1, 2)


def composed_maps(calibration: TactileCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Raw-frame source coordinates of every rectified pixel: float32 `(map_x, map_y)`, each (roi_h, roi_w)."""
    roi_w, roi_h = calibration.roi_size
    matrix, _ = roi_transform(calibration)
    ys, xs = np.mgrid[0:roi_h, 0:roi_w].astype(np.float64)
    grid = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)], axis=0)  # (3, N)
    source = np.linalg.inv(matrix) @ grid
    undistorted = (source[:2] / source[2:]).T  # (N, 2) in the undistorted frame
    raw = undistorted_to_raw(undistorted, calibration)
    map_x = raw[:, 0].reshape(roi_h, roi_w).astype(np.float32)
    map_y = raw[:, 1].reshape(roi_h, roi_w).astype(np.float32)
    return map_x, map_y


class TactileRectifier:
    """Raw LVTG finger frame -> rectified gel patch with one fixed-point remap.

    Args:
        calibration: The finger's calibration (intrinsics, ROI corners, patch size).

    Attributes:
        roi_residual: RMS residual (px) of the least-squares ROI fit (0 for the perspective warp).
    """

    def __init__(self, calibration: TactileCalibration):
        self.calibration = calibration
        self._map_x, self._map_y = composed_maps(calibration)
        self._fixed_xy, self._fixed_frac = cv2.convertMaps(self._map_x, self._map_y, cv2.CV_16SC2)
        self.roi_matrix, self.roi_residual = roi_transform(calibration)
        self.image_size = calibration.image_size
        self.roi_size = calibration.roi_size

    def _check(self, raw: np.ndarray) -> None:
        if not isinstance(raw, np.ndarray) or raw.dtype != np.uint8 or raw.ndim != 3 or raw.shape[2] != 3:
            desc = f"{raw.dtype} {raw.shape}" if isinstance(raw, np.ndarray) else type(raw).__name__
            raise CalibrationError(f"raw tactile frame must be uint8 (H, W, 3), got {desc}")
        self.calibration.check_frame_size(raw.shape[1], raw.shape[0])

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        """Rectify one raw RGB frame, uint8 (h, w, 3) -> uint8 (roi_h, roi_w, 3)."""
        self._check(raw)
        return cv2.remap(
            raw, self._fixed_xy, self._fixed_frac, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )

    def maps_float(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the float32 composed maps `(map_x, map_y)`, each (roi_h, roi_w), for the torch path."""
        return self._map_x.copy(), self._map_y.copy()

    def undistort(self, raw: np.ndarray) -> np.ndarray:
        """The whole undistorted frame (for figures and ROI picking; not used per frame)."""
        self._check(raw)
        cal = self.calibration
        if cal.distortion_model == "none":
            return raw.copy()
        k = cal.camera_matrix
        map1, map2 = cv2.fisheye.initUndistortRectifyMap(
            k, cal.dist_coeffs.reshape(4, 1), np.eye(3), k, cal.image_size, cv2.CV_16SC2
        )
        return cv2.remap(raw, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

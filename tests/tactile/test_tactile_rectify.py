"""The fused remap: identity, a known affine warp recovered, and agreement with the two-step path."""

import cv2
import numpy as np
import pytest
from tactile_helpers import fisheye_calibration, smooth_gel

from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration, roi_target_corners
from lerobot_lvtg.tactile.rectify import (
    TactileRectifier,
    fit_affine,
    raw_to_undistorted,
    roi_transform,
    undistorted_to_raw,
)


def test_identity_calibration_is_bit_exact():
    frame = smooth_gel(48, 64)
    rectifier = TactileRectifier(TactileCalibration.identity((64, 48)))
    np.testing.assert_array_equal(rectifier(frame), frame)


def _known_affine_scene(roi_size=(80, 50)):
    """A gel patch placed in a 200x150 frame by a known rotation + scale + shear."""
    gel = smooth_gel(roi_size[1], roi_size[0], seed=3)
    angle, scale, shear = np.deg2rad(12.0), 1.3, 0.15
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    linear = scale * rot @ np.array([[1.0, shear], [0.0, 0.9]])
    patch_to_frame = np.hstack([linear, [[60.0], [25.0]]])  # (2, 3): patch pixel -> frame pixel
    frame = cv2.warpAffine(gel, patch_to_frame, (200, 150), flags=cv2.INTER_CUBIC)
    corners = roi_target_corners(roi_size) @ linear.T + patch_to_frame[:, 2]
    return gel, frame, corners, patch_to_frame


def test_known_affine_warp_is_recovered():
    gel, frame, corners, patch_to_frame = _known_affine_scene()
    cal = TactileCalibration.identity((200, 150)).replace(roi_corners=corners, roi_size=(80, 50))
    matrix, residual = roi_transform(cal)
    assert residual < 1e-9
    expected = np.linalg.inv(np.vstack([patch_to_frame, [0, 0, 1]]))
    np.testing.assert_allclose(matrix, expected, atol=1e-9)
    rectified = TactileRectifier(cal)(frame)
    inner = (slice(3, -3), slice(3, -3))  # the warped patch's own border is interpolated against black
    diff = np.abs(rectified.astype(int) - gel.astype(int))[inner]
    assert diff.mean() < 1.0 and diff.max() <= 6


def test_affine_residual_reports_a_non_parallelogram():
    src = roi_target_corners((80, 50)) + [[0, 0], [0, 0], [4.0, 3.0], [0, 0]]
    _, residual = fit_affine(src, roi_target_corners((80, 50)))
    # Least squares spreads one corner's 5 px error over all four: RMS = 5 px * sqrt(1/16 * ... ) > 0.
    assert 0.5 < residual < 5.0


def test_perspective_warp_hits_the_four_corners_exactly():
    cal = fisheye_calibration(roi_warp="perspective", distortion_model="none")
    matrix, residual = roi_transform(cal)
    assert residual < 1e-6
    mapped = cv2.perspectiveTransform(cal.roi_corners.reshape(-1, 1, 2), matrix).reshape(-1, 2)
    np.testing.assert_allclose(mapped, roi_target_corners(cal.roi_size), atol=1e-6)


def test_distort_and_undistort_points_are_inverse():
    cal = fisheye_calibration()
    pts = np.array([[30.0, 20.0], [79.0, 60.5], [130.0, 100.0]])
    np.testing.assert_allclose(raw_to_undistorted(undistorted_to_raw(pts, cal), cal), pts, atol=1e-3)


@pytest.mark.parametrize("warp", ["affine", "perspective"])
def test_fused_remap_matches_undistort_then_warp(warp):
    """One fused remap == cv2.fisheye undistortion followed by the ROI warp (up to interpolation)."""
    cal = fisheye_calibration(roi_warp=warp)
    raw = smooth_gel(120, 160, seed=5)
    fused = TactileRectifier(cal)(raw)
    k, d = cal.camera_matrix, cal.dist_coeffs.reshape(4, 1)
    undistorted = cv2.fisheye.undistortImage(raw, k, d, Knew=k, new_size=cal.image_size)
    matrix, _ = roi_transform(cal)
    two_step = cv2.warpPerspective(undistorted, matrix, cal.roi_size, flags=cv2.INTER_LINEAR)
    diff = np.abs(fused.astype(int) - two_step.astype(int))
    assert diff.mean() < 0.6 and diff.max() <= 4


def test_maps_float_are_raw_coordinates():
    cal = fisheye_calibration()
    map_x, map_y = TactileRectifier(cal).maps_float()
    assert map_x.shape == map_y.shape == (cal.roi_size[1], cal.roi_size[0]) and map_x.dtype == np.float32
    # The corner pixels of the patch come from the (distorted) raw positions of the ROI corners.
    expected = undistorted_to_raw(cal.roi_corners, cal)
    got = np.array([[map_x[0, 0], map_y[0, 0]], [map_x[0, -1], map_y[0, -1]], [map_x[-1, -1], map_y[-1, -1]]])
    _, residual = roi_transform(cal)
    np.testing.assert_allclose(got, expected[:3], atol=residual * 2 + 1e-3)


def test_wrong_frame_is_rejected():
    rectifier = TactileRectifier(fisheye_calibration())
    with pytest.raises(CalibrationError, match="image_size"):
        rectifier(smooth_gel(480, 640))
    with pytest.raises(CalibrationError, match="uint8"):
        rectifier(smooth_gel(120, 160).astype(np.float32))

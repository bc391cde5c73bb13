"""The pipeline figure of `lvtg-calibrate show`: raw, undistorted, ROI, dark, bright, enhanced."""

from __future__ import annotations

import cv2
import numpy as np

from lerobot_lvtg.tactile.calibration import TactileCalibration
from lerobot_lvtg.tactile.enhance import TactileEnhancer
from lerobot_lvtg.tactile.rectify import TactileRectifier

_PANEL_HEIGHT = 240
_LABEL_HEIGHT = 28


def _panel(image: np.ndarray, label: str, height: int = _PANEL_HEIGHT) -> np.ndarray:
    """Resize to `height` (nearest for small patches, so pixels stay visible) and add a label bar."""
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    scale = height / image.shape[0]
    width = max(1, int(round(image.shape[1] * scale)))
    interp = cv2.INTER_NEAREST if scale > 1 else cv2.INTER_AREA
    body = cv2.resize(image, (width, height), interpolation=interp)
    bar = np.full((_LABEL_HEIGHT, width, 3), 255, np.uint8)
    cv2.putText(bar, label, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, body])


def pipeline_figure(calibration: TactileCalibration, raw: np.ndarray) -> np.ndarray:
    """One RGB uint8 image with the stages of the calibration pipeline for `raw` (2 rows of 3 panels)."""
    rectifier = TactileRectifier(calibration)
    undistorted = rectifier.undistort(raw)
    polygon = np.rint(calibration.roi_corners).astype(np.int32).reshape(-1, 1, 2)
    outlined = cv2.polylines(undistorted.copy(), [polygon], True, (255, 60, 60), 2, cv2.LINE_AA)
    roi = rectifier(raw)
    reference = calibration.require_reference()
    enhanced = TactileEnhancer(reference, calibration.alpha, calibration.gain)(roi)
    top = [
        _panel(raw, "raw"),
        _panel(outlined, "undistorted + ROI"),
        _panel(roi, f"ROI {calibration.roi_size[0]}x{calibration.roi_size[1]}"),
    ]
    bottom = [
        _panel(enhanced[..., 0], f"dark (gain {calibration.gain:g})"),
        _panel(enhanced[..., 1], "bright"),
        _panel(enhanced, f"enhanced (alpha {calibration.alpha:.3f})"),
    ]
    rows = []
    for panels in (top, bottom):
        row = np.hstack([np.pad(p, ((0, 0), (4, 4), (0, 0)), constant_values=255) for p in panels])
        rows.append(row)
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 4), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    return np.vstack(rows)

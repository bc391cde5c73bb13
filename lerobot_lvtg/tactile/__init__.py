"""Tactile calibration (fisheye intrinsics, ROI, reference, alpha), the fused remap and the contact
enhancement of the LVTG paper, plus the LeRobot processor step `lvtg_tactile_enhance`."""

from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.tactile.enhance import TactileEnhancer, attenuation_mask, enhance
from lerobot_lvtg.tactile.rectify import TactileRectifier

__all__ = [
    "CalibrationError",
    "TactileCalibration",
    "TactileEnhancer",
    "TactileRectifier",
    "attenuation_mask",
    "enhance",
]

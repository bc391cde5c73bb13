"""Small raw LVTG-like sources for the camera and recording tests: a calibration, PNG folders, FFV1 video.

Raw frames are 96x72 (w x h) RGB with a bright LED gradient, a pigment texture and per-frame noise; the
calibration has a real (mild) fisheye distortion and a tilted gel quadrilateral rectified to 48x32.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from lerobot_lvtg.tactile.calibration import TactileCalibration
from lerobot_lvtg.tactile.rectify import TactileRectifier

RAW_SIZE = (96, 72)  # (w, h)
ROI_SIZE = (48, 32)  # (w, h)


def raw_frames(num: int, seed: int = 0, press: bool = False) -> list[np.ndarray]:
    """`num` distinct raw RGB frames uint8 (72, 96, 3)."""
    w, h = RAW_SIZE
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    base = 50.0 * np.exp(0.8 * y / h) + 6.0 * np.sin(0.5 * x) * np.cos(0.4 * y)
    frames = []
    for i in range(num):
        grey = base + rng.normal(0.0, 2.0, base.shape)
        if press:
            grey -= 25.0 * np.exp(-((x - 30 - 5 * i) ** 2 + (y - 36) ** 2) / 60.0)
        rgb = np.stack([grey, grey * 0.97, grey * 0.92], axis=-1)
        frames.append(np.clip(np.rint(rgb), 0, 255).astype(np.uint8))
    return frames


def make_calibration(reference_from: np.ndarray | None = None, alpha: float = 0.8) -> TactileCalibration:
    """A fisheye calibration for RAW_SIZE frames; reference = rectified `reference_from` if given."""
    w, h = RAW_SIZE
    cal = TactileCalibration(
        camera_matrix=np.array([[70.0, 0.0, (w - 1) / 2], [0.0, 70.0, (h - 1) / 2], [0.0, 0.0, 1.0]]),
        dist_coeffs=np.array([0.04, -0.01, 0.002, 0.0]),
        image_size=RAW_SIZE,
        roi_corners=np.array([[22.0, 16.0], [74.0, 14.0], [75.0, 54.0], [21.0, 56.0]]),
        roi_size=ROI_SIZE,
        alpha=alpha,
    )
    if reference_from is not None:
        cal = cal.replace(reference=TactileRectifier(cal)(reference_from))
    return cal


def write_png_folder(folder: Path, frames_rgb: list[np.ndarray]) -> Path:
    """Write RGB frames as lossless PNGs `000000.png`, ... (OpenCV writes BGR)."""
    folder.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(frames_rgb):
        cv2.imwrite(str(folder / f"{i:06d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    return folder


def write_ffv1_video(path: Path, frames_rgb: list[np.ndarray], fps: int = 30) -> Path:
    """Write RGB frames as a lossless FFV1 .avi (bit-exact on read-back)."""
    h, w = frames_rgb[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (w, h))
    if not writer.isOpened():
        raise RuntimeError("OpenCV cannot write FFV1 here")
    for frame in frames_rgb:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def two_finger_sources(tmp_path: Path) -> dict:
    """The recording tests' two fingers: `lvtg` camera settings (left from a PNG folder, right from an FFV1
    video of other frames, each with its own calibration), the calibrations and the raw frames they play."""
    left_cal = make_calibration(reference_from=raw_frames(1, seed=9)[0])
    right_cal = make_calibration(reference_from=raw_frames(1, seed=8)[0], alpha=0.6)
    left_frames, right_frames = raw_frames(5, seed=1, press=True), raw_frames(4, seed=2, press=True)
    left = {
        "type": "lvtg", "index_or_path": write_png_folder(tmp_path / "left_raw", left_frames), "fps": 30,
        "width": 96, "height": 72, "calibration_path": left_cal.save(tmp_path / "calib" / "left.json"),
        "warmup_s": 0, "drift_threshold": None,
    }  # fmt: skip
    right = {
        **left, "index_or_path": write_ffv1_video(tmp_path / "right_raw.avi", right_frames),
        "calibration_path": right_cal.save(tmp_path / "calib" / "right.json"),
    }  # fmt: skip
    return {"left": left, "right": right, "left_cal": left_cal, "right_cal": right_cal,
            "left_frames": left_frames, "right_frames": right_frames}  # fmt: skip

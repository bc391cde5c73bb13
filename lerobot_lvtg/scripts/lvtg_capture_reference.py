"""Capture an LVTG finger's no-contact reference from the live camera and write it into its calibration.

The reference (the mean of `--num_frames` rectified frames with nothing touching the gel) is what the
contact enhancement compares every frame with, and what the camera's drift check at connect compares
fresh frames with. Re-capture it when the camera warns about drift (gel wear, LED ageing).

Steps: open the camera with its calibration, wait `warmup_s`, average the frames, report the change
against the previous reference, and save the calibration atomically (JSON + `<stem>_reference.png`).

```shell
lvtg-capture-reference --camera.index_or_path=/dev/video2 --camera.width=640 --camera.height=480 \\
    --camera.fps=30 --camera.calibration_path=calib/tactile_left.json --num_frames=30
```
"""

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_lvtg.cameras.lvtg.camera_lvtg import LVTGCamera
from lerobot_lvtg.cameras.lvtg.configuration_lvtg import LVTGCameraConfig
from lerobot_lvtg.utils.errors import command


@dataclass
class CaptureReferenceConfig:
    # The finger; `calibration_path` is required (the file the reference is written into).
    camera: LVTGCameraConfig
    # Number of no-contact frames averaged into the reference.
    num_frames: int = 30
    # Where to write the updated calibration; default: over `camera.calibration_path`.
    output_path: Path | None = None

    def __post_init__(self) -> None:
        if self.camera.calibration_path is None:
            raise ValueError("`camera.calibration_path` is required: the reference is written into it.")
        if self.num_frames < 1:
            raise ValueError(f"`num_frames` must be >= 1, got {self.num_frames}")


def capture_reference(cfg: CaptureReferenceConfig) -> Path:
    """Capture the reference and save the calibration; returns the calibration path written."""
    # The drift check would compare against the reference being replaced: skip it; capture rectified frames.
    camera_cfg = replace(cfg.camera, drift_threshold=None, output="rectified")
    camera = LVTGCamera(camera_cfg)
    camera.connect()
    try:
        previous = camera.calibration.reference
        reference = camera.capture_reference(cfg.num_frames)
    finally:
        camera.disconnect()
    if previous is not None:
        change = float(np.mean(np.abs(reference.astype(np.float64) - previous.astype(np.float64))))
        logging.info(f"reference changed by {change:.2f} grey levels on average")
    path = camera.save_calibration(cfg.output_path)
    logging.info(f"wrote the {reference.shape[1]}x{reference.shape[0]} reference of {camera} into {path}")
    return path


@parser.wrap()
def capture_reference_cli(cfg: CaptureReferenceConfig) -> Path:
    return capture_reference(cfg)


@command("lvtg-capture-reference")
def main() -> None:
    init_logging()
    capture_reference_cli()


if __name__ == "__main__":
    main()

"""Attach LVTG calibration files to an existing dataset (`lvtg-attach-calibration`).

A dataset recorded with stock `lerobot-record`, imported by other tools or downloaded with tactile image keys
has no `meta/lvtg_calibration/`, so nothing knows how to enhance its tactile frames. This stores calibration
files with it, checked against its frame sizes (raw frames: the calibration's `image_size`; rectified or
enhanced frames: its `roi_size`), with what the stored frames are. The policy preprocessor and
`lvtg-pretrain` then find them like those of a dataset recorded with `lvtg-record`.

Example:
    ```shell
    lvtg-attach-calibration --dataset.repo_id=user/grasp --dataset.root=data/grasp \\
        --calibrations="{tactile_left: calib/left.json, tactile_right: calib/right.json}" --representation=rectified
    ```
"""

import json
import logging
from dataclasses import dataclass, field

import numpy as np
from lerobot.configs import parser
from lerobot.utils.constants import HF_LEROBOT_HOME
from lerobot.utils.utils import init_logging

from lerobot_lvtg.constants import camera_key, camera_name
from lerobot_lvtg.datasets.tactile_calibration import (
    REPRESENTATIONS,
    load_dataset_calibrations_by_camera,
    save_dataset_calibrations,
)
from lerobot_lvtg.scripts.lvtg_convert_dataset import SourceDatasetConfig
from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.utils.errors import UsageError, command
from lerobot_lvtg.utils.paths import require_dataset_root

logger = logging.getLogger(__name__)


@dataclass
class AttachCalibrationConfig:
    dataset: SourceDatasetConfig
    # Camera name (the `<name>` of `observation.images.<name>`) -> calibration JSON from `lvtg-calibrate`.
    calibrations: dict[str, str] = field(default_factory=dict)
    # What the stored frames of these cameras are: "raw" (before undistortion and ROI), "rectified" or
    # "enhanced".
    representation: str = "rectified"
    # Replace a calibration already stored for one of the cameras (otherwise a different one is refused).
    overwrite: bool = False

    def __post_init__(self):
        if not self.calibrations:
            raise UsageError("`calibrations` is empty; give {camera_name: calibration.json, ...}")
        if self.representation not in REPRESENTATIONS:
            raise UsageError(
                f"`representation` must be one of {list(REPRESENTATIONS)}, got {self.representation!r}"
            )


def _same_calibration(a: TactileCalibration, b: TactileCalibration) -> bool:
    """Equal numbers and reference pixels (the stored copy's reference file name differs)."""
    names = ("camera_matrix", "dist_coeffs", "distortion_model", "image_size", "roi_corners", "roi_size",
             "roi_warp", "alpha", "gain", "reference")  # fmt: skip
    return all(np.array_equal(np.asarray(getattr(a, n)), np.asarray(getattr(b, n))) for n in names)


def attach(cfg: AttachCalibrationConfig) -> dict[str, TactileCalibration]:
    """Check and store the calibrations; returns them by camera name."""
    root = (
        require_dataset_root(cfg.dataset.root, cfg.dataset.repo_id) or HF_LEROBOT_HOME / cfg.dataset.repo_id
    )
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    stored, _ = load_dataset_calibrations_by_camera(root)
    calibrations = {}
    for camera, path in cfg.calibrations.items():
        key = camera_key(camera)
        if key not in features or features[key]["dtype"] not in ("image", "video"):
            cameras = sorted(camera_name(k) for k, f in features.items()
                             if f["dtype"] in ("image", "video"))  # fmt: skip
            raise UsageError(
                f"`calibrations`: camera {camera!r} is not an image feature of {root}; cameras: {cameras}"
            )
        calibration = TactileCalibration.load(path)
        height, width = features[key]["shape"][:2]
        expected = calibration.image_size if cfg.representation == "raw" else calibration.roi_size
        what = "image_size" if cfg.representation == "raw" else "roi_size"
        if tuple(expected) != (width, height):
            raise CalibrationError(
                f"`calibrations`: camera {camera!r} stores {width}x{height} frames but {path} has {what} "
                f"{expected[0]}x{expected[1]} (for {cfg.representation} frames)"
            )
        if camera in stored and not _same_calibration(stored[camera], calibration) and not cfg.overwrite:
            raise UsageError(
                f"`calibrations`: camera {camera!r} already has a different calibration stored in {root}; "
                "pass --overwrite=true to replace it"
            )
        calibrations[camera] = calibration
    save_dataset_calibrations(root, calibrations, dict.fromkeys(calibrations, cfg.representation))
    for camera in calibrations:
        logger.info(
            f"attached {cfg.calibrations[camera]} to {camera} ({cfg.representation} frames) in {root}"
        )
    return calibrations


@parser.wrap()
def attach_cli(cfg: AttachCalibrationConfig) -> None:
    init_logging()
    attach(cfg)


@command("lvtg-attach-calibration")
def main() -> None:
    attach_cli()


if __name__ == "__main__":
    main()

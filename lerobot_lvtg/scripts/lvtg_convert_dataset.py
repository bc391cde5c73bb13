"""Convert a LeRobot dataset's tactile frames (raw or rectified) into enhanced frames, in a new dataset.

The enhancement is the paper's [dark, bright, corrected reference] image (`lerobot_lvtg.tactile.enhance`)
computed with each finger's calibration: by default the calibrations stored with the dataset
(`meta/lvtg_calibration/`), or calibration files given per camera. Tactile frames stay lossless PNG;
everything else (videos, state, action, tasks, episode metadata) is copied unchanged. Training on the
result needs no tactile processor step; training on the original with the `lvtg_tactile_enhance` step
gives the same images.

```shell
lvtg-convert-dataset --dataset.repo_id=local/lvtg_grasp --dataset.root=data/lvtg_grasp \\
    --new_root=data/lvtg_grasp_enhanced
# raw frames, calibrations from files:
lvtg-convert-dataset --dataset.repo_id=local/raw --dataset.root=data/raw --new_root=data/raw_enhanced \\
    --input=raw --calibrations='{tactile_left: calib/left.json, tactile_right: calib/right.json}'
```
"""

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import parser
from lerobot.utils.constants import HF_LEROBOT_HOME
from lerobot.utils.utils import init_logging

from lerobot_lvtg.datasets.convert import convert_dataset
from lerobot_lvtg.tactile.calibration import TactileCalibration
from lerobot_lvtg.utils.errors import OutputExistsError, call_command
from lerobot_lvtg.utils.paths import require_dataset_root, require_writable_dir

logger = logging.getLogger(__name__)


@dataclass
class SourceDatasetConfig:
    # Dataset identifier; with `root` unset the dataset is looked up in $HF_LEROBOT_HOME/<repo_id>.
    repo_id: str
    # Local root of the dataset.
    root: Path | None = None


@dataclass
class ConvertDatasetConfig:
    dataset: SourceDatasetConfig
    # Root of the new dataset (must not exist); default $HF_LEROBOT_HOME/<new_repo_id>.
    new_root: Path | None = None
    # Identifier of the new dataset; default "<repo_id>_enhanced".
    new_repo_id: str | None = None
    # Per camera name, a calibration JSON; default: the calibrations stored with the dataset.
    calibrations: dict[str, str] = field(default_factory=dict)
    # What the stored tactile frames are: "rectified" (roi_size) or "raw" (image_size).
    input: str = "rectified"


def run(cfg: ConvertDatasetConfig) -> Path:
    src_root = cfg.dataset.root or HF_LEROBOT_HOME / cfg.dataset.repo_id
    new_repo_id = cfg.new_repo_id or f"{cfg.dataset.repo_id}_enhanced"
    dst_root = cfg.new_root or HF_LEROBOT_HOME / new_repo_id
    require_dataset_root(src_root, cfg.dataset.repo_id)
    if Path(dst_root).exists():
        raise OutputExistsError(
            f"`new_root`: output dataset {dst_root} already exists; choose another folder"
        )
    require_writable_dir(Path(dst_root), "new_root")  # written beside it, then renamed
    calibrations = {name: TactileCalibration.load(path) for name, path in cfg.calibrations.items()} or None
    return convert_dataset(src_root, dst_root, calibrations, cfg.input)


@parser.wrap()
def convert(cfg: ConvertDatasetConfig) -> Path:
    return run(cfg)


def main() -> int:
    """Console entry point `lvtg-convert-dataset`; returns the exit status (2 for bad input)."""
    init_logging()
    return call_command(convert, "lvtg-convert-dataset")


if __name__ == "__main__":
    sys.exit(main())

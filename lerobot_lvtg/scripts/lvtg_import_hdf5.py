"""Import ACT/ALOHA-style HDF5 episodes (one file per episode) into a `LeRobotDataset`.

Defaults cover the ACT/ALOHA layout (`/observations/qpos`, `/observations/images/<cam>`, `/action`), which
FreeTacMan also uses for its tactile cameras, and TactileACT's (`--layout=tactileact`). Tactile cameras
are stored losslessly; a finger calibration rectifies raw frames and is stored with the dataset.

Example:

```shell
lvtg-import-hdf5 \
    --files='[aloha_episodes/]' --fps=50 \
    --tactile_cameras='{gel_left: tactile_left, gel_right: tactile_right}' \
    --calibration.tactile_left=calib/left.json --calibration.tactile_right=calib/right.json \
    --dataset.repo_id=user/aloha_tactile --dataset.single_task="insert the peg" \
    --push_to_hub=false
```
"""

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_lvtg.data_import.hdf5 import HDF5ImportConfig, import_hdf5
from lerobot_lvtg.utils.errors import command


@parser.wrap()
def import_hdf5_episodes(cfg: HDF5ImportConfig):
    """Run the import (bad input raises `DataImportError`, which `main` reports in one line, exit status 2)."""
    result = import_hdf5(cfg)
    print(f"{result.num_episodes} episodes, {result.num_frames} frames -> {result.root}")
    return result


@command("lvtg-import-hdf5")
def main():
    """Console entry point `lvtg-import-hdf5`."""
    init_logging()
    import_hdf5_episodes()


if __name__ == "__main__":
    main()

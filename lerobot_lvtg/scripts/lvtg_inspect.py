"""Print a dataset's tactile summary and write a contact sheet PNG, to see whether the tactile stream is alive.

The summary lists every tactile key (size, lossless or not), the calibration stored with the dataset
(present, hash, matching the frame size) and the frames with contact per episode (dark-channel energy of
the enhancement). The contact sheet shows RGB and both fingers' raw and enhanced frames at a few
timestamps of one episode.

Example:

```shell
lvtg-inspect --dataset.repo_id=user/lvtg_wipe --dataset.root=data/lvtg_wipe \
    --episode=0 --num_timestamps=4 --output=contact_sheet.png
```
"""

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_lvtg.datasets.inspection import (
    DEFAULT_CONTACT_THRESHOLD,
    contact_sheet,
    inspect_dataset,
)
from lerobot_lvtg.utils.errors import UsageError, command
from lerobot_lvtg.utils.io import write_json_atomic, write_png_atomic
from lerobot_lvtg.utils.paths import require_dataset_root, require_writable_dir


@dataclass
class InspectDatasetConfig:
    """The dataset to inspect.

    Args:
        repo_id: Dataset id.
        root: Local dataset folder (None: LeRobot's cache for `repo_id`).
    """

    repo_id: str = ""
    root: Path | None = None


@dataclass
class InspectConfig:
    """Settings of `lvtg-inspect`.

    Args:
        dataset: The dataset.
        episode: Episode of the contact sheet.
        num_timestamps: Rows (evenly spaced timestamps) of the contact sheet.
        output: Contact sheet PNG; None = `lvtg_contact_sheet_<name>_ep<episode>.png` in the current folder.
        contact_threshold: Mean darkening (grey levels) above which a frame counts as in contact.
        json_path: Also write the summary as JSON here.
    """

    dataset: InspectDatasetConfig = field(default_factory=InspectDatasetConfig)
    episode: int = 0
    num_timestamps: int = 4
    output: Path | None = None
    contact_threshold: float = DEFAULT_CONTACT_THRESHOLD
    json_path: Path | None = None

    def __post_init__(self) -> None:
        if self.episode < 0:
            raise ValueError(f"`episode` must be >= 0, got {self.episode}")
        if self.num_timestamps < 1:
            raise ValueError(f"`num_timestamps` must be >= 1, got {self.num_timestamps}")
        if not math.isfinite(self.contact_threshold) or self.contact_threshold < 0:
            raise ValueError(
                f"`contact_threshold` must be a finite number >= 0, got {self.contact_threshold}"
            )


@parser.wrap()
def inspect_tactile(cfg: InspectConfig):
    """Load the dataset, print the summary, write the contact sheet (and JSON)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if not cfg.dataset.repo_id:
        raise UsageError("`dataset.repo_id` is required")
    # A missing folder is named here; LeRobot would create it and then try the Hub.
    root = require_dataset_root(cfg.dataset.root, cfg.dataset.repo_id)
    name = cfg.dataset.repo_id.replace("/", "_")
    output = cfg.output or Path(f"lvtg_contact_sheet_{name}_ep{cfg.episode}.png")
    require_writable_dir(Path(output).parent, "output")
    if cfg.json_path is not None:
        require_writable_dir(Path(cfg.json_path).parent, "json_path")
    dataset = LeRobotDataset(cfg.dataset.repo_id, root=root)
    summary = inspect_dataset(dataset, cfg.contact_threshold)
    print(summary.format())
    if not 0 <= cfg.episode < summary.num_episodes:
        raise UsageError(f"`episode` {cfg.episode} is out of range ({summary.num_episodes} episodes)")
    sheet, frames = contact_sheet(dataset, cfg.episode, cfg.num_timestamps)
    write_png_atomic(output, sheet)
    print(f"contact sheet (episode {cfg.episode}, frames {frames}) -> {output}")
    if cfg.json_path is not None:
        content = asdict(summary) | {"root": str(summary.root)}
        write_json_atomic(cfg.json_path, content)
    return summary


@command("lvtg-inspect")
def main():
    """Console entry point `lvtg-inspect`."""
    init_logging()
    inspect_tactile()


if __name__ == "__main__":
    main()

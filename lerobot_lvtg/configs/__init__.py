"""The ready `lerobot-train` and `lerobot-record` configs, shipped with the package.

`policy/*.json` (the paper's `act_lvtg` variants and their CPU profiles) and `robot/*.yaml` (robots with
LVTG fingers) live here, so that an installed wheel carries them; the checkout's top-level `configs/policy`
and `configs/robot` are links to these folders. `lvtg-configs --output_dir=configs` writes them out, after
which the `--config_path=configs/...` examples of the README work without a clone.
"""

from pathlib import Path

CONFIG_DIR = Path(__file__).parent
# Sub-folder -> file pattern of the shipped configs.
CONFIG_GROUPS = {"policy": "*.json", "robot": "*.yaml"}


def packaged_configs() -> dict[str, Path]:
    """The shipped config files, by path relative to `CONFIG_DIR` (`policy/act_lvtg_raw.json`, ...)."""
    return {
        f"{group}/{path.name}": path
        for group, pattern in CONFIG_GROUPS.items()
        for path in sorted((CONFIG_DIR / group).glob(pattern))
    }

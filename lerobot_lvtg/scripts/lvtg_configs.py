"""Write out the ready `lerobot-train` / `lerobot-record` configs shipped with the package (`lvtg-configs`).

A checkout has them in `configs/`; an installed wheel carries the same files in `lerobot_lvtg/configs/`.
This copies them into `--output_dir` (`policy/*.json`, `robot/*.yaml`), so that the README's
`--config_path=configs/...` examples work without a clone. Without `--output_dir` it lists them.
A file that exists with other content is refused unless `--overwrite=true`; identical files are left alone.

```shell
lvtg-configs --output_dir=configs
lvtg-record --config_path=configs/robot/so101_follower_lvtg.yaml --robot.port=/dev/ttyACM0 ...
```
"""

import logging
from dataclasses import dataclass
from pathlib import Path

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_lvtg.configs import packaged_configs
from lerobot_lvtg.utils.errors import OutputExistsError, command
from lerobot_lvtg.utils.io import write_bytes_atomic
from lerobot_lvtg.utils.paths import require_writable_dir


@dataclass
class ConfigsConfig:
    # Folder to write `policy/` and `robot/` into; None lists the shipped files instead.
    output_dir: Path | None = None
    # Replace files in `output_dir` whose content differs from the shipped config.
    overwrite: bool = False


def write_configs(output_dir: str | Path, overwrite: bool = False) -> list[Path]:
    """Copy every shipped config into `output_dir`; returns the paths written or already identical.

    Raises:
        OutputExistsError: A file exists with other content and `overwrite` is false (nothing is written).
        NotWritableError: `output_dir` cannot be created or written to.
    """
    output_dir = require_writable_dir(output_dir, "output_dir")
    shipped = {output_dir / rel: src.read_bytes() for rel, src in packaged_configs().items()}
    differing = [dst for dst, data in shipped.items() if dst.is_file() and dst.read_bytes() != data]
    if differing and not overwrite:
        raise OutputExistsError(
            f"`output_dir`: {differing[0]} exists with other content"
            + (f" (and {len(differing) - 1} more)" if len(differing) > 1 else "")
            + "; pass --overwrite=true to replace it"
        )
    for dst, data in shipped.items():
        if not (dst.is_file() and dst.read_bytes() == data):
            write_bytes_atomic(dst, data)
    return list(shipped)


@parser.wrap()
def configs_cli(cfg: ConfigsConfig) -> None:
    init_logging()
    if cfg.output_dir is None:
        for rel, path in packaged_configs().items():
            print(f"{rel}\t{path}")
        return
    written = write_configs(cfg.output_dir, overwrite=cfg.overwrite)
    logging.info(f"wrote {len(written)} configs into {cfg.output_dir} (policy/, robot/)")


@command("lvtg-configs")
def main() -> None:
    configs_cli()


if __name__ == "__main__":
    main()

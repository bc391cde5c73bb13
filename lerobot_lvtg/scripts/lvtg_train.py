"""`lvtg-train`: LeRobot's `lerobot-train`, with the training dataset decoded once into memory.

Same arguments, outputs, checkpoints and resume as `lerobot-train` (it runs LeRobot's own `train()`); the
only difference is where samples come from: `InMemoryLeRobotDataset` decodes every frame once at start-up
and then serves each sample by indexing tensors, identical to what `LeRobotDataset` returns. Worth it for
datasets that fit in RAM (frames x bytes per frame; a 200-episode sim dataset is about 1 GB) on machines
with few cores, where decoding is a large share of a training step.

Example:
    ```shell
    lvtg-train --policy.type=act_lvtg --policy.tactile_mode=raw --dataset.repo_id=local/lvtg_sim_fragile \\
        --dataset.root=data/lvtg_sim_fragile --batch_size=8 --steps=5000 --output_dir=outputs/raw
    ```
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import lerobot.scripts.lerobot_train as lerobot_train

from lerobot_lvtg.datasets.in_memory import wrap_in_memory
from lerobot_lvtg.utils.errors import command


@contextlib.contextmanager
def datasets_in_memory() -> Iterator[None]:
    """While active, `lerobot_train.train` builds its datasets as usual and then decodes them into memory."""
    original = lerobot_train.make_train_eval_datasets

    def make_in_memory(cfg):
        train_dataset, eval_dataset = original(cfg)
        return wrap_in_memory(train_dataset), wrap_in_memory(eval_dataset)

    lerobot_train.make_train_eval_datasets = make_in_memory
    try:
        yield
    finally:
        lerobot_train.make_train_eval_datasets = original


@command("lvtg-train")
def main() -> None:
    with datasets_in_memory():
        lerobot_train.main()


if __name__ == "__main__":
    main()

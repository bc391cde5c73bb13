"""Contrastive visuo-tactile pretraining of the LVTG encoder on a `LeRobotDataset` (paper stage 1).

Steps:
1. Reads the dataset directly (`--dataset.repo_id`, `--dataset.root`); positives are the RGB and tactile
   frames of the same row; episodes are split into train / held-out (`--val_fraction` or `--val_episodes`).
2. Enhances tactile frames with the calibrations stored in the dataset (`--tactile_enhance=auto`).
3. Trains f_t, g_v, g_t and tau with the symmetric InfoNCE loss (f_v frozen), with mild scale/crop/brightness
   augmentation, checkpointing atomically to `<output_dir>/checkpoints/` (`--resume=true` continues).
4. Evaluates retrieval on the held-out episodes (trained vs untrained) and writes
   `<output_dir>/eval/eval_encoder.json`, `embedding_map.png` and the metrics into the model card.

Example:

```shell
lvtg-pretrain \
    --dataset.repo_id=local/lvtg_synthetic --dataset.root=/path/to/dataset \
    --output_dir=outputs/lvtg_encoder --steps=5000 --batch_size=128 --optimizer.lr=1e-4 \
    --encoder.visual_image_size='[224, 224]' --encoder.tactile_image_size='[224, 224]' \
    --num_workers=4 --save_freq=1000 --wandb.enable=false
```

Data parallel (negatives are the global batch, `--batch_size` is global and split over the processes; on a
machine without GPUs the same command runs CPU processes with the gloo backend):

```shell
accelerate launch --multi_gpu --num_processes=2 -m lerobot_lvtg.scripts.lvtg_pretrain \
    --dataset.repo_id=... --batch_size=256
```
"""

import logging

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_lvtg.encoder.training import LVTGPretrainConfig, pretrain
from lerobot_lvtg.utils.errors import command


@parser.wrap()
def pretrain_cli(cfg: LVTGPretrainConfig):
    """Run `pretrain` with the parsed config (it logs the evaluation table)."""
    result = pretrain(cfg)
    if result.metrics is not None:
        logging.info(f"Final checkpoint: {result.checkpoint_dir}")
    return result


@command("lvtg-pretrain")
def main():
    init_logging()
    pretrain_cli()


if __name__ == "__main__":
    main()

"""Evaluate an LVTG encoder checkpoint on held-out episodes of a `LeRobotDataset`.

Reports top-1 / top-k retrieval RGB->tactile and tactile->RGB among K candidates for the checkpoint and for
the same architecture untrained (with chance levels), optionally a linear probe of contact, and writes
`eval_encoder.json` and `embedding_map.png` (2-D PCA coloured by episode phase or contact).

The held-out episodes default to the ones recorded in the checkpoint's `split.json` (written by
`lvtg-pretrain`), else every episode of the dataset.

Example:

```shell
lvtg-eval-encoder \
    --encoder_path=outputs/lvtg_encoder/checkpoints/last/pretrained_model \
    --dataset.repo_id=local/lvtg_synthetic --dataset.root=/path/to/dataset \
    --output_dir=outputs/lvtg_encoder_eval --eval.num_candidates=32
```
"""

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import torch
from lerobot.configs import parser
from lerobot.configs.default import DatasetConfig
from lerobot.utils.utils import init_logging

from lerobot_lvtg.encoder.data import check_dataset_features, episode_rows, make_tactile_input
from lerobot_lvtg.encoder.evaluation import RetrievalEvalConfig, evaluate_encoder, format_table
from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder
from lerobot_lvtg.encoder.training import SPLIT_FILE
from lerobot_lvtg.utils.errors import OutputExistsError, UsageError, command
from lerobot_lvtg.utils.paths import require_dataset_root, require_local_or_hub_path, require_writable_dir

RESULT_FILES = ("eval_encoder.json", "embedding_map.png")


@dataclass
class EvalEncoderConfig:
    """`lvtg-eval-encoder` options.

    Args:
        dataset: The dataset (`--dataset.repo_id`, `--dataset.root`).
        encoder_path: Local checkpoint folder (`.../pretrained_model`) or Hub repo id of an encoder.
        output_dir: Where the JSON and PNG go.
        val_episodes: Held-out episodes; default from the checkpoint's `split.json`, else all.
        train_episodes: Episodes the contact probe is fitted on; default from `split.json`.
        tactile_enhance: "auto" | "always" | "never"; must give the representation the encoder expects.
        device: Torch device; default cuda when available.
        eval: Retrieval / probe options.
        overwrite: Replace the results of an earlier evaluation in `output_dir` (refused otherwise).
    """

    dataset: DatasetConfig
    encoder_path: str = ""
    output_dir: Path = Path("outputs/lvtg_eval_encoder")
    val_episodes: list[int] | None = None
    train_episodes: list[int] | None = None
    tactile_enhance: str = "auto"
    device: str | None = None
    eval: RetrievalEvalConfig = field(default_factory=RetrievalEvalConfig)
    overwrite: bool = False

    def __post_init__(self) -> None:
        if not self.encoder_path:
            raise ValueError("`encoder_path` is required (a checkpoint folder or a Hub repo id).")
        require_local_or_hub_path(self.encoder_path, "encoder_path")


def check_output_dir(output_dir: Path, overwrite: bool) -> None:
    """Refuse to replace an earlier evaluation's results in `output_dir` unless `overwrite`; and a read-only one.

    Raises:
        OutputExistsError: `output_dir` holds `eval_encoder.json` or `embedding_map.png` and not `overwrite`.
        NotWritableError: `output_dir` (or the folder it would be created in) is read-only.
    """
    earlier = [output_dir / name for name in RESULT_FILES if (output_dir / name).exists()]
    if earlier and not overwrite:
        raise OutputExistsError(
            f"`output_dir`: {earlier[0]} holds an earlier evaluation; pass --overwrite=true to replace it "
            "or choose another --output_dir"
        )
    if earlier:
        logging.warning(f"Replacing the earlier results in {output_dir} (--overwrite=true).")
    require_writable_dir(output_dir, "output_dir")


@parser.wrap()
def eval_encoder(cfg: EvalEncoderConfig) -> dict:
    """Load the encoder and the dataset, check they match, evaluate, write JSON + PNG."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    check_output_dir(Path(cfg.output_dir), cfg.overwrite)
    root = require_dataset_root(cfg.dataset.root, cfg.dataset.repo_id)
    device = torch.device(cfg.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    model = LVTGEncoder.from_pretrained(cfg.encoder_path).to(device).eval()
    dataset = LeRobotDataset(cfg.dataset.repo_id, root=root, video_backend=cfg.dataset.video_backend)
    shapes = check_dataset_features(dataset.meta.features, model.config)
    tactile_input = make_tactile_input(dataset.root, model.config.tactile_keys, cfg.tactile_enhance)
    if tactile_input.representation != model.config.tactile_representation:
        raise UsageError(
            f"The encoder expects `{model.config.tactile_representation}` tactile images but this dataset gives "
            f"`{tactile_input.representation}` ones (`tactile_enhance={cfg.tactile_enhance}`)."
        )
    for key, expected in model.config.input_shapes.items():
        actual = {**shapes, **tactile_input.output_shapes}.get(key)
        if actual is not None and list(actual) != list(expected):
            raise UsageError(
                f"`{key}` is {actual} in this dataset but the encoder was trained on {expected}."
            )
    for key, h in model.config.tactile_calibration_hashes.items():
        if tactile_input.calibration_hashes.get(key, h) != h:
            logging.warning(f"The calibration of {key} differs from the one the encoder was trained with.")

    split = {}
    split_file = Path(cfg.encoder_path) / SPLIT_FILE
    if split_file.is_file():
        split = json.loads(split_file.read_text())
    val_eps = cfg.val_episodes if cfg.val_episodes is not None else split.get("val_episodes")
    if val_eps is None:
        val_eps = list(range(dataset.meta.total_episodes))
    train_eps = cfg.train_episodes if cfg.train_episodes is not None else split.get("train_episodes")
    bad = [e for e in [*val_eps, *(train_eps or [])] if not 0 <= e < dataset.meta.total_episodes]
    if bad:
        raise UsageError(f"Episodes {bad} are not in the dataset (0..{dataset.meta.total_episodes - 1}).")
    results = evaluate_encoder(
        model,
        dataset,
        episode_rows(dataset, val_eps),
        tactile_input,
        cfg.eval,
        train_rows=episode_rows(dataset, train_eps) if train_eps else None,
        output_dir=cfg.output_dir,
        device=device,
    )
    results["val_episodes"] = val_eps
    print(format_table(results))
    logging.info(f"Wrote {cfg.output_dir / 'eval_encoder.json'}")
    return results


@command("lvtg-eval-encoder")
def main():
    init_logging()
    eval_encoder()


if __name__ == "__main__":
    main()

"""The LVTG two-stage pipeline end to end on the embedded synthetic dataset (the README's `make demo`).

Steps (each a stock command, run as a subprocess exactly as a user would type it):
1. Builds the synthetic LVTG dataset (`lerobot_lvtg.datasets.synthetic`) under `<output_dir>/dataset`,
   with its tactile calibrations; the last `held_out_episodes` episodes are held out of every training.
2. `lvtg-pretrain`: contrastive visuo-tactile pretraining of the LVTG encoder (stage 1), evaluated by
   held-out retrieval.
3. `lerobot-train --config_path=configs/policy/act_lvtg_<variant>_cpu.json` for the paper's three variants:
   vision-only ACT, ACT + raw tactile, ACT + the frozen pretrained encoder (stage 2).
4. Inference on the held-out episodes through LeRobot's factory and processors: chunk L1 loss
   (normalised units), action error in the dataset's units, and the same error with the tactile input
   shuffled across the batch (how much each policy relies on touch).
5. Prints the table and writes `<output_dir>/demo_results.json`.

This runs on the synthetic fixture dataset until the simulated benchmark lands; its numbers say that the
pipeline works, not how well the paper's method does on real contact-rich tasks.

Example:

```shell
HF_HUB_OFFLINE=1 lvtg-demo --output_dir=outputs/lvtg_demo
```
"""

import json
import logging
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

VARIANTS = {"vision": "ACT (vision-only)", "raw": "+Tactile, no pretraining", "pretrained": "+Pretraining"}
REPO_ID = "local/lvtg_synthetic"
DEMO_MARKER = ".lvtg_demo"


@dataclass
class DemoConfig:
    """`lvtg-demo` options.

    Args:
        output_dir: Run folder (dataset, encoder, policies, results). A folder from a previous demo run is
            replaced; any other existing folder is an error unless `overwrite`.
        overwrite: Delete an existing `output_dir` first.
        num_episodes: Episodes of the synthetic dataset.
        episode_length: Frames per episode.
        held_out_episodes: Last episodes kept out of pretraining and policy training, for evaluation.
        pretrain_steps: `lvtg-pretrain` optimiser steps.
        pretrain_batch_size: `lvtg-pretrain` batch size (in-batch negatives + 1).
        pretrain_lr: `lvtg-pretrain` AdamW learning rate. 1e-3, not the paper's 1e-4: the demo's budget is
            a couple of hundred steps, after which 1e-4 leaves the encoder near chance retrieval.
        pretrain_cache_visual_features: Compute the frozen f_v once per frame (visual augmentation off).
        policy_steps: `lerobot-train` steps of each policy variant.
        policy_batch_size: `lerobot-train` batch size.
        variants: Which of "vision", "raw", "pretrained" to train.
        config_dir: Folder of the `act_lvtg_<variant>_cpu.json` training configs; default: the checkout's
            `configs/policy/`.
        seed: Seed of the dataset and of every training run.
    """

    output_dir: Path = Path("outputs/lvtg_demo")
    overwrite: bool = False
    num_episodes: int = 10
    episode_length: int = 40
    held_out_episodes: int = 2
    pretrain_steps: int = 200
    pretrain_batch_size: int = 32
    pretrain_lr: float = 1e-3
    pretrain_cache_visual_features: bool = True
    policy_steps: int = 120
    policy_batch_size: int = 8
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    config_dir: Path | None = None
    seed: int = 0

    def __post_init__(self):
        unknown = [v for v in self.variants if v not in VARIANTS]
        if unknown:
            raise ValueError(f"`variants` has unknown entries {unknown}; choose from {list(VARIANTS)}.")
        if not 0 < self.held_out_episodes < self.num_episodes:
            raise ValueError(
                f"`held_out_episodes` must be in [1, num_episodes - 1]. Got {self.held_out_episodes} of "
                f"{self.num_episodes}."
            )


def _progress(message: str, start: float) -> None:
    print(f"[lvtg-demo {time.monotonic() - start:6.1f}s] {message}", flush=True)


def _run(cmd: list[str], log_file: Path, env: dict[str, str]) -> str:
    """Run one pipeline stage, log its output to `log_file`; raise with the log's tail on failure."""
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    log_file.write_text(out.stdout + out.stderr)
    if out.returncode != 0:
        tail = "\n".join((out.stdout + out.stderr).splitlines()[-30:])
        raise RuntimeError(
            f"`{' '.join(cmd[:4])} ...` failed (exit {out.returncode}); log {log_file}:\n{tail}"
        )
    return out.stdout + out.stderr


def _config_dir(cfg: DemoConfig) -> Path:
    folder = cfg.config_dir or Path(__file__).resolve().parents[2] / "configs" / "policy"
    if not (folder / "act_lvtg_vision_cpu.json").is_file():
        raise FileNotFoundError(
            f"No act_lvtg_*_cpu.json training configs in {folder}; pass --config_dir=<checkout>/configs/policy."
        )
    return folder


def _last_logged(log: str, name: str) -> float | None:
    values = re.findall(rf"\b{name}:([0-9.eE+-]+)", log)
    return float(values[-1]) if values else None


def evaluate_policy(checkpoint: Path, root: Path, episodes: list[int], batch_size: int = 16) -> dict:
    """Held-out metrics of one checkpoint, loaded with LeRobot's factory and processors.

    Returns:
        {"l1_loss": chunk L1 in normalised units (ACT's loss, eval mode), "action_mae": mean |a - a_hat|
        over the chunk in the dataset's units, "action_mae_touch_shuffled": the same with the tactile
        tokens shuffled across the batch (None for vision-only)}.
    """
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.constants import ACTION

    import lerobot_lvtg  # noqa: F401  (registers act_lvtg in this process)

    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    cfg.pretrained_path = checkpoint
    meta = LeRobotDataset(REPO_ID, root=root, episodes=episodes).meta
    fps = meta.fps
    dataset = LeRobotDataset(
        REPO_ID,
        root=root,
        episodes=episodes,
        delta_timestamps={ACTION: [i / fps for i in range(cfg.chunk_size)]},
    )
    policy = make_policy(cfg, ds_meta=dataset.meta)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(checkpoint))
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False, drop_last=True)
    sums = {"l1_loss": 0.0, "action_mae": 0.0, "action_mae_touch_shuffled": 0.0}
    n_batches = 0
    has_touch = cfg.tactile_mode != "none"
    policy.eval()
    with torch.no_grad():
        for batch in loader:
            target = batch[ACTION]
            batch = {
                k: v
                for k, v in batch.items()
                if k.startswith("observation.") or k in (ACTION, "action_is_pad")
            }
            processed = pre(dict(batch))
            loss, _ = policy.forward(processed)
            sums["l1_loss"] += float(loss)
            for diag, key in (("none", "action_mae"), ("shuffle", "action_mae_touch_shuffled")):
                if diag == "shuffle" and not has_touch:
                    continue
                policy.config.tactile_diagnostic = diag
                chunk = policy.predict_action_chunk(processed)  # (B, H, D), normalised
                actions = post(chunk.reshape(-1, chunk.shape[-1])).reshape(chunk.shape)
                valid = ~batch["action_is_pad"]
                sums[key] += float((actions - target).abs()[valid].mean())
            policy.config.tactile_diagnostic = "none"
            n_batches += 1
    result = {k: v / max(n_batches, 1) for k, v in sums.items()}
    if not has_touch:
        result["action_mae_touch_shuffled"] = None
    return result


def _table(results: dict) -> str:
    lines = []
    retrieval = results.get("retrieval")
    if retrieval:
        lines.append(
            f"Stage 1 (lvtg-pretrain), held-out retrieval over K={retrieval['num_candidates']} candidates "
            f"(chance {retrieval['chance_top1']:.3f}):"
        )
        for key, value in retrieval["trained"].items():
            if isinstance(value, float) and key.endswith("top1"):
                lines.append(f"  {key:<28} trained {value:.3f}   untrained {retrieval['untrained'][key]:.3f}")
    lines.append("")
    lines.append("Stage 2 (lerobot-train act_lvtg), held-out episodes:")
    header = (
        f"  {'variant':<26}{'train L1':>11}{'held-out L1':>13}{'action MAE':>12}{'MAE, touch shuffled':>21}"
    )
    lines.append(header)
    for variant, res in results["policies"].items():
        shuffled = res["action_mae_touch_shuffled"]
        lines.append(
            f"  {VARIANTS[variant]:<26}{res['train_l1_loss'] if res['train_l1_loss'] is not None else float('nan'):>11.3f}"
            f"{res['l1_loss']:>13.3f}{res['action_mae']:>12.4f}"
            f"{(f'{shuffled:.4f}' if shuffled is not None else '-'):>21}"
        )
    lines.append("")
    lines.append(
        "Data: the embedded synthetic LVTG dataset (until the simulated benchmark lands). Action MAE is in the "
        "dataset's joint units over the whole chunk; 'touch shuffled' gives each sample another sample's "
        "tactile input (tactile_diagnostic=shuffle)."
    )
    return "\n".join(lines)


@parser.wrap()
def demo(cfg: DemoConfig) -> dict:
    """Run the pipeline (see the module docstring) and return the results dict."""
    from lerobot_lvtg.datasets.synthetic import SyntheticLVTGSpec, build_synthetic_dataset

    start = time.monotonic()
    out = Path(cfg.output_dir)
    if out.exists():
        # A previous demo run (marked) is replaced, so `make demo` can be rerun; anything else is kept.
        if not (cfg.overwrite or (out / DEMO_MARKER).is_file()):
            raise FileExistsError(f"{out} exists; pass --overwrite=true or another --output_dir.")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / DEMO_MARKER).write_text("written by lvtg-demo; the folder is replaced by the next run\n")
    logs = out / "logs"
    logs.mkdir()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    env.setdefault("HF_LEROBOT_HOME", str(out / "hf_lerobot"))
    config_dir = _config_dir(cfg)

    _progress(
        "running on the embedded synthetic dataset (the simulated benchmark is not wired in yet)", start
    )
    root = out / "dataset"
    spec = SyntheticLVTGSpec(num_episodes=cfg.num_episodes, episode_length=cfg.episode_length, seed=cfg.seed)
    build_synthetic_dataset(root, spec, repo_id=REPO_ID)
    train_eps = list(range(cfg.num_episodes - cfg.held_out_episodes))
    held_out = list(range(cfg.num_episodes - cfg.held_out_episodes, cfg.num_episodes))
    _progress(
        f"dataset: {cfg.num_episodes} episodes x {cfg.episode_length} frames, held out {held_out}", start
    )
    dataset_args = [f"--dataset.repo_id={REPO_ID}", f"--dataset.root={root}"]
    results: dict = {"config": {k: str(v) for k, v in asdict(cfg).items()}, "policies": {}}

    encoder_path = None
    if "pretrained" in cfg.variants:
        _progress(f"stage 1: lvtg-pretrain, {cfg.pretrain_steps} steps", start)
        pre_dir = out / "encoder"
        _run(
            [
                sys.executable, "-m", "lerobot_lvtg.scripts.lvtg_pretrain", *dataset_args,
                f"--output_dir={pre_dir}", f"--steps={cfg.pretrain_steps}",
                f"--batch_size={cfg.pretrain_batch_size}", "--num_workers=0", "--save_freq=0",
                "--log_freq=20", f"--seed={cfg.seed}", f"--val_episodes={held_out}",
                "--wandb.enable=false", "--progress_bar=false", f"--optimizer.lr={cfg.pretrain_lr}",
                f"--cache_visual_features={str(cfg.pretrain_cache_visual_features).lower()}",
                f"--augmentation.visual={str(not cfg.pretrain_cache_visual_features).lower()}",
            ],
            logs / "lvtg_pretrain.log",
            env,
        )  # fmt: skip
        encoder_path = pre_dir / "checkpoints" / "last" / "pretrained_model"
        eval_file = pre_dir / "eval" / "eval_encoder.json"
        results["retrieval"] = json.loads(eval_file.read_text()) if eval_file.is_file() else None

    for variant in cfg.variants:
        _progress(f"stage 2: lerobot-train act_lvtg [{variant}], {cfg.policy_steps} steps", start)
        run_dir = out / f"policy_{variant}"
        extra = [f"--policy.tactile_encoder_path={encoder_path}"] if variant == "pretrained" else []
        log = _run(
            [
                sys.executable, "-m", "lerobot.scripts.lerobot_train",
                f"--config_path={config_dir / f'act_lvtg_{variant}_cpu.json'}", *dataset_args,
                f"--dataset.episodes={train_eps}", f"--steps={cfg.policy_steps}",
                f"--batch_size={cfg.policy_batch_size}", f"--save_freq={cfg.policy_steps}",
                f"--log_freq={max(1, cfg.policy_steps // 4)}", f"--seed={cfg.seed}",
                f"--output_dir={run_dir}", *extra,
            ],
            logs / f"lerobot_train_{variant}.log",
            env,
        )  # fmt: skip
        _progress(f"inference [{variant}] on held-out episodes {held_out}", start)
        checkpoint = run_dir / "checkpoints" / "last" / "pretrained_model"
        metrics = evaluate_policy(checkpoint, root, held_out)
        metrics["train_l1_loss"] = _last_logged(log, "l1_loss")
        results["policies"][variant] = metrics

    results["elapsed_s"] = time.monotonic() - start
    tmp = out / ".demo_results.json.tmp"
    tmp.write_text(json.dumps(results, indent=2, default=str))
    tmp.replace(out / "demo_results.json")
    print()
    print(_table(results))
    _progress(f"done; results in {out / 'demo_results.json'}", start)
    return results


def main():
    init_logging()
    logging.getLogger().setLevel(logging.WARNING)  # the stages log to <output_dir>/logs
    demo()


if __name__ == "__main__":
    main()

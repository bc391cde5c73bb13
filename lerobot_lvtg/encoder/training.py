"""The `lvtg-pretrain` training loop (paper Algorithm 1, stage 1), usable from Python and the CLI.

Checkpoints follow `lerobot-train`'s layout and reuse its state savers (safetensors + JSON, no pickle)::

    <output_dir>/checkpoints/000500/pretrained_model/{config.json, model.safetensors, README.md, train_config.json}
    <output_dir>/checkpoints/000500/training_state/{training_step.json, rng_state.safetensors,
        optimizer_state.safetensors, optimizer_param_groups.json, scheduler_state.json, augmentation_rng.safetensors}
    <output_dir>/checkpoints/last -> 000500

Each checkpoint is written into a hidden temporary folder that is renamed into place once complete, and
`last` is replaced by an atomic rename of a new symlink, so a kill at any moment leaves `last` pointing to
a complete checkpoint.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace

import torch
from lerobot.common.train_utils import get_step_identifier, load_training_state, save_training_state
from lerobot.configs.default import DatasetConfig, WandBConfig
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import ConstantWithWarmupSchedulerConfig, LRSchedulerConfig
from lerobot.utils.constants import (
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT_LINK,
    PRETRAINED_MODEL_DIR,
    TRAINING_STATE_DIR,
)
from safetensors.torch import load_file, save_file

from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.data import (
    AugmentationConfig,
    GlobalBatchSampler,
    PairAugment,
    PairDataset,
    TactileInput,
    check_dataset_features,
    episode_rows,
    episode_split,
    make_tactile_input,
    tactile_channel_stats,
)
from lerobot_lvtg.encoder.evaluation import RetrievalEvalConfig, evaluate_encoder, format_table
from lerobot_lvtg.encoder.modeling_lvtg_encoder import VISUAL_FEATURES_KEY, LVTGEncoder
from lerobot_lvtg.utils.errors import InputNotFoundError, OutputExistsError
from lerobot_lvtg.utils.paths import (
    remove_stale_temp_dirs,
    require_dataset_root,
    require_safetensors_file,
    require_writable_dir,
)

logger = logging.getLogger(__name__)

TRAIN_CONFIG_FILE = "train_config.json"
SPLIT_FILE = "split.json"
AUGMENTATION_STATE_FILE = "augmentation_rng.safetensors"


@dataclass
class LVTGPretrainConfig:
    """`lvtg-pretrain` options (paper defaults: batch 128, AdamW lr 1e-4).

    Args:
        dataset: LeRobot's dataset options (`--dataset.repo_id`, `--dataset.root`, `--dataset.episodes`,
            `--dataset.video_backend`); the other fields of LeRobot's `DatasetConfig` are not used here.
        encoder: The encoder architecture (`--encoder.tactile_fusion=mean`, ...).
        output_dir: Run folder; must not exist unless `resume`. Default `outputs/lvtg_pretrain/<time>`.
        job_name: Name of the run (wandb).
        resume: Continue from `<output_dir>/checkpoints/last` (weights, optimizer, scheduler, RNG, step).
        seed: Seed of the initialisation, the batch order, the split and the augmentations.
        steps: Number of optimiser steps.
        batch_size: Global batch size: the number of in-batch negatives + 1, split over the processes.
        num_workers: DataLoader workers per process.
        log_freq: Steps between log lines (and wandb points).
        save_freq: Steps between checkpoints (the last step is always saved); <= 0 saves only the last.
        val_fraction: Fraction of episodes held out (seeded), unless `val_episodes` is given.
        val_episodes: Explicit held-out episode indices.
        tactile_enhance: "auto" (enhance when the dataset stores calibrations), "always" or "never", as the
            policy's `tactile_enhance` (`resolve_tactile_enhancement`).
        augmentation: Scale/crop/brightness augmentation of both modalities (on by default).
        cache_visual_features: Precompute the frozen f_v features of every training row once and skip RGB
            decoding and the f_v pass in training; needs `augmentation.visual=false`.
        optimizer: AdamW; weight decay is not applied to biases, batch-norm parameters and the temperature.
        scheduler: Learning-rate schedule (LeRobot's scheduler configs); null for a constant rate.
        eval: Held-out retrieval evaluation run after training.
        wandb: LeRobot's wandb options (`--wandb.enable=true`).
        push_to_hub: Push the final encoder (weights, config, model card) to `repo_id`.
        repo_id: Hub repository of the encoder.
        progress_bar: Show a tqdm bar with loss, temperature and throughput.
    """

    dataset: DatasetConfig
    encoder: LVTGEncoderConfig = field(default_factory=LVTGEncoderConfig)
    output_dir: Path | None = None
    job_name: str | None = None
    resume: bool = False
    seed: int = 1000
    steps: int = 5000
    batch_size: int = 128
    num_workers: int = 4
    log_freq: int = 50
    save_freq: int = 1000
    val_fraction: float = 0.2
    val_episodes: list[int] | None = None
    tactile_enhance: str = "auto"
    augmentation: AugmentationConfig = field(default_factory=AugmentationConfig)
    cache_visual_features: bool = False
    optimizer: AdamWConfig = field(default_factory=lambda: AdamWConfig(lr=1e-4, weight_decay=1e-2))
    scheduler: LRSchedulerConfig | None = field(
        default_factory=lambda: ConstantWithWarmupSchedulerConfig(num_warmup_steps=100)
    )
    eval: RetrievalEvalConfig = field(default_factory=RetrievalEvalConfig)
    wandb: WandBConfig = field(default_factory=WandBConfig)
    push_to_hub: bool = False
    repo_id: str | None = None
    progress_bar: bool = True

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"`steps` must be >= 1. Got {self.steps}.")
        if self.batch_size < 2:
            raise ValueError(f"`batch_size` must be >= 2 (in-batch negatives). Got {self.batch_size}.")
        if self.cache_visual_features and self.augmentation.enable and self.augmentation.visual:
            raise ValueError(
                "`cache_visual_features=true` needs `augmentation.visual=false`: cached f_v features are only "
                "valid for un-augmented RGB frames."
            )
        if self.push_to_hub and not self.repo_id:
            raise ValueError("`push_to_hub=true` needs `repo_id`.")

    def to_dict(self) -> dict:
        d = asdict(self)
        # Only the dataset options this command uses (LeRobot's DatasetConfig has many more).
        d["dataset"] = {k: d["dataset"][k] for k in ("repo_id", "root", "episodes", "video_backend")}
        d["output_dir"] = str(self.output_dir) if self.output_dir is not None else None
        if self.scheduler is not None:
            d["scheduler"] = {"type": self.scheduler.type, **asdict(self.scheduler)}
        return json.loads(json.dumps(d, default=str))


@dataclass
class PretrainResult:
    """What `pretrain` returns: the final checkpoint, the per-step losses and wall times (data + update,
    without checkpointing) of this run, and the evaluation metrics."""

    checkpoint_dir: Path
    output_dir: Path
    losses: dict[int, float]
    metrics: dict | None
    step_seconds: dict[int, float] = field(default_factory=dict)


# -------------------------------------------------------------------------------------- checkpoints
def last_checkpoint_dir(output_dir: Path) -> Path:
    """The checkpoint `last` points to.

    Raises:
        FileNotFoundError: No complete checkpoint in `output_dir`.
    """
    last = Path(output_dir) / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK
    if not last.exists():
        raise InputNotFoundError(f"No checkpoint to resume from in `output_dir`: {last} does not exist")
    return last.resolve()


def _replace_symlink_atomically(link: Path, target_name: str) -> None:
    tmp = link.with_name(f".{link.name}.tmp-{os.getpid()}")
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(target_name)
    os.replace(tmp, link)  # rename(2) over the old link: readers see the old or the new target, never none


def save_checkpoint_atomic(
    output_dir: Path,
    step: int,
    total_steps: int,
    model: LVTGEncoder,
    optimizer: torch.optim.Optimizer,
    scheduler,
    augment: PairAugment,
    train_config: dict,
    num_processes: int,
    batch_size: int,
) -> Path:
    """Write checkpoint `step` into a temporary folder, rename it into place, then repoint `last`."""
    root = Path(output_dir) / CHECKPOINTS_DIR
    root.mkdir(parents=True, exist_ok=True)
    final = root / get_step_identifier(step, total_steps)
    tmp = root / f".{final.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    pretrained = tmp / PRETRAINED_MODEL_DIR
    model.save_pretrained(pretrained)
    (pretrained / TRAIN_CONFIG_FILE).write_text(json.dumps(train_config, indent=2))
    split = {
        k: model.model_card_info[k] for k in ("train_episodes", "val_episodes") if k in model.model_card_info
    }
    (pretrained / SPLIT_FILE).write_text(json.dumps(split))
    save_training_state(tmp, step, optimizer, scheduler, num_processes=num_processes, batch_size=batch_size)
    save_file(augment.state_dict(), str(tmp / TRAINING_STATE_DIR / AUGMENTATION_STATE_FILE))
    if final.exists():  # a re-run of the same step: move the old one aside first
        old = root / f".{final.name}.old-{os.getpid()}"
        final.rename(old)
        tmp.rename(final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(final)
    _replace_symlink_atomically(root / LAST_CHECKPOINT_LINK, final.name)
    return final


# ------------------------------------------------------------------------------------------- helpers
def _param_groups(model: LVTGEncoder, weight_decay: float) -> list[dict]:
    """Trainable parameters; no weight decay on biases, norm parameters and the temperature (as CLIP)."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (decay if p.ndim >= 2 and "logit_scale" not in name else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


@torch.no_grad()
def _visual_features_of_rows(
    model: LVTGEncoder, dataset, rows: list[int], batch_size: int, num_workers: int, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """(dataset indices (N,), frozen f_v features (N, C_v)) of `rows`, decoding only the RGB frames."""
    cfg = model.config
    ds = PairDataset(dataset, rows, cfg, decode_visual=True)
    ds.keys = [cfg.visual_key]
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, num_workers=num_workers)
    indices, feats = [], []
    for batch in loader:
        indices.append(batch["index"])
        feats.append(model.visual_features(batch[cfg.visual_key].to(device)).cpu())
    return torch.cat(indices), torch.cat(feats)


def compute_visual_cache(
    model: LVTGEncoder, dataset, rows: list[int], batch_size: int, num_workers: int, device: torch.device
) -> torch.Tensor:
    """Frozen f_v features (len(dataset), C_v) for `rows` (other rows stay zero), indexed by `index`."""
    indices, feats = _visual_features_of_rows(model, dataset, rows, batch_size, num_workers, device)
    cache = torch.zeros(len(dataset), model.visual_dim)
    cache[indices] = feats
    return cache


@torch.no_grad()
def visual_feature_stats(
    model: LVTGEncoder,
    dataset,
    rows: list[int],
    visual_cache: torch.Tensor | None,
    num_workers: int,
    device: torch.device,
    max_rows: int = 1024,
) -> dict[str, torch.Tensor]:
    """Mean/std of the pooled f_v features over the training rows (the cache, or up to `max_rows` evenly
    spaced rows), for `LVTGEncoder.set_normalization`. Near-constant features (std below 1 % of the median
    std: dead units) are only centred, so noise is not blown up."""
    if visual_cache is not None:
        feats = visual_cache[rows]
    else:  # only the sampled rows' features, not a (len(dataset), C_v) table
        rows = rows[:: max(1, len(rows) // max_rows)][:max_rows]
        _, feats = _visual_features_of_rows(model, dataset, rows, 64, num_workers, device)
    feats = feats.double()
    mean, std = feats.mean(dim=0), feats.std(dim=0)
    std = torch.where(std < 1e-2 * std.median(), torch.ones_like(std), std)
    return {"visual_feature_mean": mean.float(), "visual_feature_std": std.float()}


def prepare_batch(
    batch: dict,
    device: torch.device,
    tactile_input: TactileInput,
    augment: PairAugment,
    visual_cache: torch.Tensor | None,
    rank: int = 0,
    world_size: int = 1,
) -> dict:
    """Move to the device, enhance tactile frames, attach cached f_v features, augment."""
    batch = {
        k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()
    }
    batch = tactile_input(batch)
    if visual_cache is not None:
        batch[VISUAL_FEATURES_KEY] = visual_cache[batch["index"].cpu()].to(device)
    return augment(batch, rank=rank, world_size=world_size)


class _WandBAdapter:
    """The attributes LeRobot's `WandBLogger` reads from a `TrainPipelineConfig`."""

    def __init__(self, cfg: LVTGPretrainConfig, output_dir: Path):
        self.wandb, self.output_dir, self.resume, self.seed = cfg.wandb, output_dir, cfg.resume, cfg.seed
        self.job_name = cfg.job_name or "lvtg_pretrain"
        self.env, self.dataset = None, cfg.dataset
        self.is_reward_model_training = False
        self.policy = SimpleNamespace(type="lvtg_encoder")
        self._cfg = cfg

    def to_dict(self) -> dict:
        return self._cfg.to_dict()


def _load_dataset(cfg: LVTGPretrainConfig):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(cfg.dataset.repo_id, root=cfg.dataset.root, video_backend=cfg.dataset.video_backend)


def make_splits(cfg: LVTGPretrainConfig, dataset) -> tuple[list[int], list[int], list[int], list[int]]:
    """(train_episodes, val_episodes, train_rows, val_rows), restricted to `dataset.episodes` if set."""
    pool = (
        list(cfg.dataset.episodes)
        if cfg.dataset.episodes is not None
        else list(range(dataset.meta.total_episodes))
    )
    bad = [e for e in pool if not 0 <= e < dataset.meta.total_episodes]
    if bad:
        raise ValueError(
            f"`dataset.episodes` {bad} are not in the dataset (0..{dataset.meta.total_episodes - 1})."
        )
    if cfg.val_episodes is not None:
        missing = [e for e in cfg.val_episodes if e not in pool]
        if missing:
            raise ValueError(f"`val_episodes` {missing} are not among the selected episodes {pool}.")
        val_eps = sorted(set(cfg.val_episodes))
        train_eps = [e for e in pool if e not in val_eps]
        if not train_eps:
            raise ValueError(f"No training episodes left: all of {pool} are held out.")
    else:
        tr, va = episode_split(len(pool), cfg.val_fraction, None, cfg.seed)
        train_eps, val_eps = [pool[i] for i in tr], [pool[i] for i in va]
    return train_eps, val_eps, episode_rows(dataset, train_eps), episode_rows(dataset, val_eps)


# ---------------------------------------------------------------------------------------- training
@dataclass
class PretrainRun:
    """Everything a `pretrain` run builds before its first step (see `build_pretrain_run`)."""

    cfg: LVTGPretrainConfig
    accelerator: object
    output_dir: Path
    dataset: object
    train_episodes: list[int]
    val_episodes: list[int]
    train_rows: list[int]
    val_rows: list[int]
    tactile_input: TactileInput
    model: LVTGEncoder
    ddp_model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: object
    augment: PairAugment
    visual_cache: torch.Tensor | None
    loader: torch.utils.data.DataLoader
    start_step: int
    resumed_from: Path | None

    @property
    def device(self) -> torch.device:
        return self.accelerator.device


def _prepare_output_dir(cfg: LVTGPretrainConfig, is_main: bool) -> tuple[Path, Path | None]:
    """The run folder and, when resuming, its checked `last` checkpoint; refuses to overwrite a run."""
    output_dir = (
        Path(cfg.output_dir)
        if cfg.output_dir
        else Path("outputs/lvtg_pretrain") / dt.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    )
    if cfg.resume:
        ckpt = last_checkpoint_dir(output_dir)
        # What a run killed while writing a checkpoint left (`.<step>.tmp-<pid>`, `.<step>.old-<pid>`).
        if is_main:
            remove_stale_temp_dirs(output_dir / CHECKPOINTS_DIR, ".*.tmp", glob=True)
            remove_stale_temp_dirs(output_dir / CHECKPOINTS_DIR, ".*.old", glob=True)
        for file in sorted(ckpt.rglob("*.safetensors")):
            require_safetensors_file(file, "resume checkpoint")
        return output_dir, ckpt
    if output_dir.exists() and any(output_dir.iterdir()):
        raise OutputExistsError(
            f"`output_dir` {output_dir} already exists; pass `--resume=true` or another folder."
        )
    require_writable_dir(output_dir, "output_dir")
    return output_dir, None


def _build_encoder(
    cfg: LVTGPretrainConfig,
    enc_cfg: LVTGEncoderConfig,
    dataset,
    train_rows: list[int],
    tactile_input: TactileInput,
    ckpt: Path | None,
) -> LVTGEncoder:
    """A fresh encoder with the dataset's input statistics, or the resumed checkpoint's (checked)."""
    if ckpt is None:
        torch.manual_seed(cfg.seed)
        model = LVTGEncoder(enc_cfg)
        st = dataset.meta.stats[enc_cfg.state_key]
        t_mean, t_std = tactile_channel_stats(dataset, train_rows, enc_cfg.tactile_keys, tactile_input)
        model.set_normalization(
            state_mean=torch.as_tensor(st["mean"]),
            state_std=torch.as_tensor(st["std"]),
            tactile_mean=t_mean,
            tactile_std=t_std,
        )
        return model
    model = LVTGEncoder.from_pretrained(ckpt / PRETRAINED_MODEL_DIR)
    if model.config.to_dict() != enc_cfg.to_dict():
        raise ValueError(
            f"The encoder config of {ckpt} differs from this run's; resume with the same `--encoder.*` options."
        )
    saved = json.loads((ckpt / PRETRAINED_MODEL_DIR / TRAIN_CONFIG_FILE).read_text())
    for name in ("seed", "batch_size", "val_fraction", "val_episodes"):
        if saved.get(name) != getattr(cfg, name):
            logger.warning(
                f"Resuming with `{name}`={getattr(cfg, name)!r} but the checkpoint was trained with "
                f"{saved.get(name)!r}: the batch order (and split) will not continue the original run."
            )
    logger.info(f"Resuming from {ckpt}.")
    return model


def build_pretrain_run(cfg: LVTGPretrainConfig) -> PretrainRun:
    """Check the output folder and the dataset, then build the encoder, optimiser, scheduler and loader."""
    from accelerate import Accelerator

    accelerator = Accelerator(cpu=not torch.cuda.is_available(), step_scheduler_with_optimizer=False)
    device = accelerator.device
    rank, world = accelerator.process_index, accelerator.num_processes
    output_dir, ckpt = _prepare_output_dir(cfg, accelerator.is_main_process)

    require_dataset_root(cfg.dataset.root, cfg.dataset.repo_id)
    dataset = _load_dataset(cfg)
    shapes = check_dataset_features(dataset.meta.features, cfg.encoder)
    train_eps, val_eps, train_rows, val_rows = make_splits(cfg, dataset)
    if cfg.batch_size > len(train_rows):
        raise ValueError(
            f"`batch_size` {cfg.batch_size} is larger than the training split: {len(train_rows)} frames in "
            f"{len(train_eps)} episodes. Lower `batch_size` or hold out fewer episodes."
        )
    tactile_input = make_tactile_input(dataset.root, cfg.encoder.tactile_keys, cfg.tactile_enhance)
    enc_cfg = replace(
        cfg.encoder,
        input_shapes={**shapes, **tactile_input.output_shapes},
        tactile_representation=tactile_input.representation,
        tactile_calibration_hashes=tactile_input.calibration_hashes,
    )
    model = _build_encoder(cfg, enc_cfg, dataset, train_rows, tactile_input, ckpt)
    model.to(device).train()
    model.model_card_info = {
        "dataset_repo_id": cfg.dataset.repo_id,
        "train_episodes": train_eps,
        "val_episodes": val_eps,
        "training_config": cfg.to_dict(),
    }

    visual_cache = None
    if cfg.cache_visual_features:
        t0 = time.perf_counter()
        visual_cache = compute_visual_cache(model, dataset, train_rows, 64, cfg.num_workers, device)
        logger.info(f"Cached f_v features of {len(train_rows)} frames in {time.perf_counter() - t0:.1f}s.")
    if ckpt is None:  # a resumed model keeps the statistics it was trained with
        model.set_normalization(
            **visual_feature_stats(model, dataset, train_rows, visual_cache, cfg.num_workers, device)
        )

    optimizer = torch.optim.AdamW(
        _param_groups(model, cfg.optimizer.weight_decay),
        lr=cfg.optimizer.lr,
        betas=cfg.optimizer.betas,
        eps=cfg.optimizer.eps,
        # PyTorch's fused kernel: the same update, without a Python loop over the tensors on CPU.
        fused=device.type in ("cpu", "cuda"),
    )
    scheduler = cfg.scheduler.build(optimizer, cfg.steps) if cfg.scheduler is not None else None
    augment = PairAugment(cfg.augmentation, enc_cfg, cfg.seed)
    start_step = 0
    if ckpt is not None:
        start_step, optimizer, scheduler = load_training_state(ckpt, optimizer, scheduler)
        augment.load_state_dict(load_file(str(ckpt / TRAINING_STATE_DIR / AUGMENTATION_STATE_FILE)))
        if start_step >= cfg.steps:
            logger.info(f"Checkpoint is at step {start_step} >= `steps` {cfg.steps}; nothing to train.")

    ddp_model, optimizer = accelerator.prepare(model, optimizer)
    sampler = GlobalBatchSampler(len(train_rows), cfg.batch_size, cfg.seed, start_step, rank, world)
    pairs = PairDataset(dataset, train_rows, enc_cfg, decode_visual=visual_cache is None)
    loader = torch.utils.data.DataLoader(
        pairs, batch_sampler=sampler, num_workers=cfg.num_workers, pin_memory=device.type == "cuda"
    )
    return PretrainRun(
        cfg=cfg, accelerator=accelerator, output_dir=output_dir, dataset=dataset, train_episodes=train_eps,
        val_episodes=val_eps, train_rows=train_rows, val_rows=val_rows, tactile_input=tactile_input,
        model=model, ddp_model=ddp_model, optimizer=optimizer, scheduler=scheduler, augment=augment,
        visual_cache=visual_cache, loader=loader, start_step=start_step, resumed_from=ckpt,
    )  # fmt: skip


def update_encoder(run: PretrainRun, raw_batch: dict) -> tuple[dict, float]:
    """One optimiser step on a loader batch (as LeRobot's `update_policy`): (loss info, grad norm)."""
    accel = run.accelerator
    batch = prepare_batch(
        raw_batch, run.device, run.tactile_input, run.augment, run.visual_cache, accel.process_index,
        accel.num_processes,
    )  # fmt: skip
    loss, info = run.ddp_model(batch)
    accel.backward(loss)
    grad_norm = accel.clip_grad_norm_(run.model.parameters(), run.cfg.optimizer.grad_clip_norm)
    run.optimizer.step()
    run.optimizer.zero_grad(set_to_none=True)
    if run.scheduler is not None:
        run.scheduler.step()
    run.model.clamp_logit_scale_()
    return info, float(grad_norm)


def save_run_checkpoint(run: PretrainRun, step: int) -> Path:
    """Checkpoint `step` (written by the main process; every process waits for it)."""
    cfg = run.cfg
    ckpt = run.output_dir / CHECKPOINTS_DIR / get_step_identifier(step, cfg.steps)
    if run.accelerator.is_main_process:
        ckpt = save_checkpoint_atomic(
            run.output_dir, step, cfg.steps, run.model, run.optimizer, run.scheduler, run.augment,
            cfg.to_dict(), run.accelerator.num_processes, cfg.batch_size,
        )  # fmt: skip
        logger.info(f"Checkpoint saved to {ckpt}.")
    run.accelerator.wait_for_everyone()
    return ckpt


def finalize_pretrain(run: PretrainRun, checkpoint: Path, wandb_logger=None) -> dict | None:
    """After the last step: the held-out retrieval evaluation (written into the checkpoint's model card)
    and the optional Hub push. Returns the evaluation metrics (None when there is no validation split)."""
    cfg, model = run.cfg, run.model
    metrics = None
    if cfg.eval.enable and run.val_rows:
        metrics = evaluate_encoder(
            model,
            run.dataset,
            run.val_rows,
            run.tactile_input,
            cfg.eval,
            train_rows=run.train_rows,
            output_dir=run.output_dir / "eval",
            device=run.device,
        )
        logger.info("\n" + format_table(metrics))
        model.model_card_info["metrics"] = metrics
        card = model.generate_model_card()
        tmp = checkpoint / PRETRAINED_MODEL_DIR / ".README.md.tmp"
        card.save(tmp)
        tmp.replace(checkpoint / PRETRAINED_MODEL_DIR / "README.md")
        if wandb_logger is not None:
            flat = {
                f"{m}/{k}": v
                for m in ("trained", "untrained")
                for k, v in metrics[m].items()
                if isinstance(v, float)
            }
            wandb_logger.log_dict(flat, step=cfg.steps, mode="eval")
    if cfg.push_to_hub:
        model.push_to_hub(cfg.repo_id)
        logger.info(f"Encoder pushed to https://huggingface.co/{cfg.repo_id}.")
    return metrics


def pretrain(cfg: LVTGPretrainConfig, stop_after_step: int | None = None) -> PretrainResult:
    """Train an LVTG encoder on a `LeRobotDataset`; see `LVTGPretrainConfig`.

    Args:
        cfg: The run configuration.
        stop_after_step: Return right after this step (and its checkpoint, if one is due) as if the run had
            been interrupted there; used to test `resume`.

    Raises:
        FileExistsError: `output_dir` exists and `resume` is false.
        KeyError / ValueError: The dataset lacks a configured key, sizes mismatch, or `batch_size` exceeds
            the training split.
    """
    run = build_pretrain_run(cfg)
    is_main = run.accelerator.is_main_process
    wandb_logger = None
    if cfg.wandb.enable and is_main:
        from lerobot.common.wandb_utils import WandBLogger

        wandb_logger = WandBLogger(_WandBAdapter(cfg, run.output_dir))

    losses: dict[int, float] = {}
    step_seconds: dict[int, float] = {}
    step = run.start_step
    last_ckpt = run.resumed_from
    end = cfg.steps if stop_after_step is None else min(cfg.steps, stop_after_step)
    pbar = None
    if cfg.progress_bar and is_main and end > step:
        from tqdm import tqdm

        pbar = tqdm(total=cfg.steps, initial=step, desc="lvtg-pretrain", dynamic_ncols=True)
    data_iter = iter(run.loader)
    window_t, window_n = time.perf_counter(), 0
    while step < end:
        t_step = time.perf_counter()
        info, grad_norm = update_encoder(run, next(data_iter))
        step += 1
        losses[step] = info["loss"]
        step_seconds[step] = time.perf_counter() - t_step
        window_n += cfg.batch_size
        if pbar is not None:
            pbar.update(1)
            elapsed = time.perf_counter() - window_t
            pbar.set_postfix(
                loss=f"{info['loss']:.4f}",
                tau=f"{info['temperature']:.4f}",
                sps=f"{window_n / max(elapsed, 1e-9):.1f}",
            )
        if step % max(1, cfg.log_freq) == 0 or step == end:
            elapsed = time.perf_counter() - window_t
            info.update(
                {
                    "step": step,
                    "lr": run.optimizer.param_groups[0]["lr"],
                    "grad_norm": grad_norm,
                    "samples_per_s": window_n / max(elapsed, 1e-9),
                }
            )
            if is_main:
                logger.info(
                    f"step {step}/{cfg.steps} loss {info['loss']:.4f} tau {info['temperature']:.4f} "
                    f"acc {info['batch_acc_v2t']:.3f} {info['samples_per_s']:.1f} samples/s"
                )
            if wandb_logger is not None:
                wandb_logger.log_dict(info, step=step)
            window_t, window_n = time.perf_counter(), 0
        if (cfg.save_freq > 0 and step % cfg.save_freq == 0) or step == cfg.steps:
            last_ckpt = save_run_checkpoint(run, step)
    if pbar is not None:
        pbar.close()
    if last_ckpt is None:
        raise RuntimeError("No checkpoint was written (the run stopped before its first checkpoint).")
    metrics = finalize_pretrain(run, last_ckpt, wandb_logger) if step == cfg.steps and is_main else None
    run.accelerator.wait_for_everyone()
    if not math.isfinite(losses.get(step, 0.0)):
        raise FloatingPointError(f"Loss is not finite at step {step}.")
    return PretrainResult(last_ckpt, run.output_dir, losses, metrics, step_seconds)

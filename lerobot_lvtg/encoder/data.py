"""Paired RGB / tactile / state rows of a `LeRobotDataset` for contrastive pretraining.

* Positives are the RGB and tactile frames of the same dataset row; splits are by episode, never by frame.
* Batches are index lists drawn from a seeded per-epoch permutation of the training rows, so the batch of
  step s is a pure function of (seed, s): resuming at step s and data-parallel sharding (each process takes
  its contiguous slice of the global batch) both reproduce the single-process run.
* Tactile frames stored rectified are turned into the paper's enhanced image by TACTILE's
  `TactileEnhanceStep`, built from the calibrations stored with the dataset.
* Augmentations (mild scale + random crop, brightness; never flips) run on the batch with their own
  generator, whose state is checkpointed.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor

from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig

logger = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------ dataset checks
def check_dataset_features(features: dict[str, dict], config: LVTGEncoderConfig) -> dict[str, list[int]]:
    """Check the dataset has every key the encoder reads; return the (C, H, W) of each image key.

    Raises:
        KeyError: A configured key is not a dataset feature (the message lists the dataset's keys).
        ValueError: A key has the wrong kind or shape.
    """
    available = sorted(features)
    shapes: dict[str, list[int]] = {}
    for role, key in [("visual_key", config.visual_key)] + [("tactile_keys", k) for k in config.tactile_keys]:
        if key not in features:
            raise KeyError(f"`encoder.{role}` {key!r} is not in the dataset. Dataset features: {available}.")
        ft = features[key]
        if ft["dtype"] not in ("image", "video") or len(ft["shape"]) != 3 or ft["shape"][2] != 3:
            raise ValueError(f"Dataset feature {key!r} must be an RGB image/video (H, W, 3). Got {ft}.")
        h, w, c = ft["shape"]
        shapes[key] = [int(c), int(h), int(w)]
    if config.state_key not in features:
        raise KeyError(
            f"`encoder.state_key` {config.state_key!r} is not in the dataset. Dataset features: {available}."
        )
    state_shape = tuple(features[config.state_key]["shape"])
    if state_shape != (config.state_dim,):
        raise ValueError(
            f"Dataset feature {config.state_key!r} has shape {state_shape}, but `encoder.state_dim` is "
            f"{config.state_dim}."
        )
    if config.tactile_image_size is None and config.tactile_fusion == "mean":
        sizes = {tuple(shapes[k]) for k in config.tactile_keys}
        if len(sizes) > 1:
            raise ValueError(
                f"Tactile keys have different sizes {sizes}; set `encoder.tactile_image_size` so that they share one."
            )
    return shapes


def episode_split(
    num_episodes: int, val_fraction: float, val_episodes: list[int] | None, seed: int
) -> tuple[list[int], list[int]]:
    """Train/validation episode indices; `val_episodes` wins over a seeded random `val_fraction`."""
    all_eps = list(range(num_episodes))
    if val_episodes is not None:
        bad = [e for e in val_episodes if e not in all_eps]
        if bad:
            raise ValueError(f"`val_episodes` {bad} are not episodes of the dataset (0..{num_episodes - 1}).")
        val = sorted(set(val_episodes))
    else:
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"`val_fraction` must be in [0, 1). Got {val_fraction}.")
        n_val = round(val_fraction * num_episodes)
        if val_fraction > 0 and num_episodes >= 2:
            n_val = max(1, n_val)
        perm = torch.randperm(num_episodes, generator=torch.Generator().manual_seed(seed)).tolist()
        val = sorted(perm[:n_val])
    train = [e for e in all_eps if e not in val]
    if not train:
        raise ValueError(f"No training episodes left: {num_episodes} episodes, validation {val}.")
    return train, val


def episode_rows(dataset, episodes: list[int]) -> list[int]:
    """Dataset row indices of the given episodes (the dataset must be loaded with all episodes)."""
    dataset.meta.ensure_readable()  # a dataset object that was just written has no episode table loaded
    eps = dataset.meta.episodes
    rows: list[int] = []
    for e in episodes:
        rows.extend(range(int(eps[e]["dataset_from_index"]), int(eps[e]["dataset_to_index"])))
    return rows


class PairDataset(torch.utils.data.Dataset):
    """Rows of a `LeRobotDataset` as {image keys, state, index, episode_index, frame_index}.

    Args:
        dataset: A `LeRobotDataset` loaded with all its episodes.
        rows: Row indices this dataset exposes (an episode split).
        config: The encoder config (which keys to return).
        decode_visual: Decode the RGB frame; False when cached f_v features replace it, which skips the video
            decoding entirely (tactile frames and state come straight from the parquet rows).
    """

    def __init__(self, dataset, rows: list[int], config: LVTGEncoderConfig, decode_visual: bool = True):
        self.dataset = dataset
        self.rows = list(rows)
        self.keys = (
            ([config.visual_key] if decode_visual else []) + list(config.tactile_keys) + [config.state_key]
        )
        self.decode_visual = decode_visual
        self.visual_is_video = config.visual_key in dataset.meta.video_keys

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, idx: int) -> dict[str, Tensor]:
        row = self.rows[idx]
        item = (
            self.dataset[row]
            if (self.decode_visual and self.visual_is_video)
            else self.dataset.hf_dataset[row]
        )
        out = {k: item[k] for k in self.keys}
        for k in ("index", "episode_index", "frame_index"):
            out[k] = item[k]
        return out


class GlobalBatchSampler:
    """Infinite batches of positions into a `PairDataset`, one seeded permutation per epoch.

    Step s uses positions [s * B, (s + 1) * B) of the concatenated epoch permutations (the last incomplete
    batch of an epoch is dropped); process `rank` of `world_size` takes its contiguous slice.
    """

    def __init__(
        self,
        num_rows: int,
        batch_size: int,
        seed: int,
        start_step: int = 0,
        rank: int = 0,
        world_size: int = 1,
    ):
        if batch_size > num_rows:
            raise ValueError(
                f"`batch_size` {batch_size} is larger than the training split ({num_rows} frames)."
            )
        if batch_size % world_size:
            raise ValueError(
                f"`batch_size` {batch_size} must be divisible by the number of processes {world_size}."
            )
        self.num_rows, self.batch_size, self.seed = num_rows, batch_size, seed
        self.start_step, self.rank, self.world_size = start_step, rank, world_size
        self.steps_per_epoch = num_rows // batch_size

    def global_batch(self, step: int) -> list[int]:
        epoch, pos = divmod(step, self.steps_per_epoch)
        perm = torch.randperm(
            self.num_rows, generator=torch.Generator().manual_seed(self.seed * 100_003 + epoch)
        )
        return perm[pos * self.batch_size : (pos + 1) * self.batch_size].tolist()

    def __iter__(self) -> Iterator[list[int]]:
        step = self.start_step
        local = self.batch_size // self.world_size
        while True:
            batch = self.global_batch(step)
            yield batch[self.rank * local : (self.rank + 1) * local]
            step += 1


# --------------------------------------------------------------------------------- tactile input
@dataclass
class TactileInput:
    """How tactile frames are turned into the encoder's input.

    Attributes:
        representation: "enhanced" or "as_stored" (recorded in the encoder config).
        transform: Batch transform {key: (B, 3, H, W) float} -> same keys, enhanced; None for as-stored.
        calibration_hashes: Content hash of the calibration used per tactile key.
        output_shapes: (C, H, W) of the transformed frames where they differ from the stored ones (raw
            frames rectified to the ROI size).
    """

    representation: str
    transform: Callable[[dict[str, Tensor]], dict[str, Tensor]] | None
    calibration_hashes: dict[str, str]
    output_shapes: dict[str, list[int]] = field(default_factory=dict)

    def __call__(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        if self.transform is None:
            return batch
        return self.transform(batch)


def make_tactile_input(root: str | Path, tactile_keys: list[str], mode: str = "auto") -> TactileInput:
    """Build the tactile transform from the calibrations stored with the dataset at `root`.

    Args:
        root: Dataset root.
        tactile_keys: The encoder's tactile keys.
        mode: `tactile_enhance`: "auto", "always" or "never" (`resolve_tactile_enhancement`).

    Raises:
        ValueError: Unknown mode, or a key without calibration where one is needed (named).
    """
    from lerobot_lvtg.datasets.tactile_enhancement import resolve_tactile_enhancement

    resolved = resolve_tactile_enhancement(root, tactile_keys, mode)
    step = resolved.step()
    if step is None:
        logger.info(f"Tactile frames are used as stored ({resolved.representation}).")
        return TactileInput(resolved.representation, None, resolved.hashes)
    keys = list(resolved.calibrations)

    def transform(batch: dict[str, Tensor]) -> dict[str, Tensor]:
        out = dict(batch)
        out.update(step.observation({k: batch[k] for k in keys}))
        return out

    logger.info(f"Tactile frames are enhanced with the dataset's calibrations ({sorted(keys)}).")
    return TactileInput(resolved.representation, transform, resolved.hashes, resolved.output_shapes())


# ------------------------------------------------------------------------------------ augmentation
@dataclass
class AugmentationConfig:
    """Mild geometric and photometric augmentation of both modalities (paper); never flips.

    Args:
        enable: Master switch.
        visual: Augment the RGB frames (must be off to cache f_v features).
        tactile: Augment the tactile frames.
        crop_scale: Range of the side fraction kept by the random crop, which is resized back to the input
            size: a random zoom of 1/scale plus a random offset (the "mild scaling and random crop").
        brightness: Multiplicative brightness jitter, factor uniform in [1 - b, 1 + b].
    """

    enable: bool = True
    visual: bool = True
    tactile: bool = True
    crop_scale: tuple[float, float] = (0.85, 1.0)
    brightness: float = 0.1

    def __post_init__(self) -> None:
        lo, hi = self.crop_scale
        if not 0.5 <= lo <= hi <= 1.0:
            raise ValueError(
                f"`augmentation.crop_scale` must satisfy 0.5 <= min <= max <= 1. Got {self.crop_scale}."
            )
        if not 0.0 <= self.brightness < 1.0:
            raise ValueError(f"`augmentation.brightness` must be in [0, 1). Got {self.brightness}.")


def random_crop_scale_brightness(
    images: Tensor,
    crop_scale: tuple[float, float],
    brightness: float,
    generator: torch.Generator,
    offset: int = 0,
    total: int | None = None,
) -> Tensor:
    """Per-image random crop + rescale to the input size and brightness factor, (B, 3, H, W) in [0, 1].

    One affine `grid_sample` per batch: output pixel (x, y) in [-1, 1]^2 reads input s * (x, y) + (tx, ty),
    with s the kept side fraction and |t| <= 1 - s so the crop stays inside the frame. No flips (s > 0).
    Parameters are drawn for `total` images (default B) and rows [offset, offset + B) are used, so that
    every process of a data-parallel run draws the same numbers for the global batch.
    """
    b = images.shape[0]
    total = b if total is None else total
    s = torch.empty(total).uniform_(crop_scale[0], crop_scale[1], generator=generator)
    t = (torch.rand(total, 2, generator=generator) * 2 - 1) * (1 - s)[:, None]
    f = 1 + (torch.rand(total, generator=generator) * 2 - 1) * brightness
    s, t, f = s[offset : offset + b], t[offset : offset + b], f[offset : offset + b]
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0], theta[:, 1, 1] = s, s
    theta[:, :, 2] = t
    theta, f = theta.to(images.device, images.dtype), f.to(images.device, images.dtype)
    grid = F.affine_grid(theta, list(images.shape), align_corners=False)
    out = F.grid_sample(images, grid, mode="bilinear", padding_mode="border", align_corners=False)
    return (out * f[:, None, None, None]).clamp(0.0, 1.0)


class PairAugment:
    """Applies `AugmentationConfig` to a global batch with a checkpointable generator.

    Parameters are drawn for the whole global batch on every process and each process keeps its slice, so
    the data-parallel batch is augmented exactly as the single-process one.
    """

    def __init__(self, cfg: AugmentationConfig, config: LVTGEncoderConfig, seed: int):
        self.cfg, self.config = cfg, config
        self.generator = torch.Generator().manual_seed(seed + 7)

    def __call__(self, batch: dict[str, Tensor], rank: int = 0, world_size: int = 1) -> dict[str, Tensor]:
        if not self.cfg.enable:
            return batch
        out = dict(batch)
        keys = ([self.config.visual_key] if self.cfg.visual else []) + (
            list(self.config.tactile_keys) if self.cfg.tactile else []
        )
        for key in keys:
            if key not in batch:
                continue
            n = batch[key].shape[0]
            # Draw for the global batch (same numbers on every process), apply to the local slice.
            out[key] = random_crop_scale_brightness(
                batch[key], self.cfg.crop_scale, self.cfg.brightness, self.generator, rank * n, n * world_size
            )
        return out

    def state_dict(self) -> dict[str, Tensor]:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.generator.set_state(state["generator"])


# ------------------------------------------------------------------------------------- statistics
@torch.no_grad()
def tactile_channel_stats(
    dataset, rows: list[int], keys: list[str], tactile_input: TactileInput, max_rows: int = 512
) -> tuple[Tensor, Tensor]:
    """Per-channel mean/std of the encoder's tactile input (after enhancement) over evenly spaced rows."""
    step = max(1, len(rows) // max_rows)
    picked = rows[::step][:max_rows]
    total = torch.zeros(3, dtype=torch.float64)
    total_sq = torch.zeros(3, dtype=torch.float64)
    count = 0
    for i in range(0, len(picked), 64):
        items = [dataset.hf_dataset[r] for r in picked[i : i + 64]]
        batch = {k: torch.stack([it[k] for it in items]) for k in keys}
        batch = tactile_input(batch)
        for k in keys:
            x = batch[k].double()
            total += x.sum(dim=(0, 2, 3))
            total_sq += (x**2).sum(dim=(0, 2, 3))
            count += x.shape[0] * x.shape[2] * x.shape[3]
    mean = total / count
    std = (total_sq / count - mean**2).clamp_min(0).sqrt()
    return mean.float(), std.float().clamp_min(1e-3)

"""Episode split, batch order / sharding and augmentation of the pretraining data pipeline."""

import pytest
import torch

from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.data import (
    AugmentationConfig,
    GlobalBatchSampler,
    PairAugment,
    episode_rows,
    episode_split,
    random_crop_scale_brightness,
)


def test_split_is_by_episode(synthetic_dataset):
    train, val = episode_split(6, 0.34, None, seed=1)
    assert len(val) == 2 and sorted(train + val) == list(range(6)) and not set(train) & set(val)
    assert episode_split(6, 0.34, None, seed=1) == (train, val)  # seeded
    assert episode_split(6, 0.2, [5], seed=1) == ([0, 1, 2, 3, 4], [5])
    rows_val = episode_rows(synthetic_dataset, val)
    episodes = synthetic_dataset.hf_dataset.select(rows_val)["episode_index"]
    assert sorted({int(e) for e in episodes}) == val and len(rows_val) == 2 * 40
    with pytest.raises(ValueError, match=r"`val_episodes` \[9\]"):
        episode_split(6, 0.2, [9], seed=0)


def test_batches_depend_only_on_seed_and_step_and_shard_contiguously():
    single = GlobalBatchSampler(50, 8, seed=3)
    it = iter(single)
    first = [next(it) for _ in range(10)]  # crosses an epoch (6 batches per epoch)
    assert first[0] == single.global_batch(0) and first[7] == single.global_batch(7)
    assert len(set(sum(first[:6], []))) == 48  # no row twice within an epoch
    resumed = iter(GlobalBatchSampler(50, 8, seed=3, start_step=7))
    assert next(resumed) == first[7]
    shards = [
        next(iter(GlobalBatchSampler(50, 8, seed=3, start_step=2, rank=r, world_size=2))) for r in (0, 1)
    ]
    assert shards[0] + shards[1] == first[2]
    with pytest.raises(ValueError, match="larger than the training split"):
        GlobalBatchSampler(5, 8, seed=0)
    with pytest.raises(ValueError, match="divisible"):
        GlobalBatchSampler(50, 9, seed=0, world_size=2)


def test_augmentation_crops_scales_and_brightens_but_never_flips():
    gen = torch.Generator().manual_seed(0)
    ramp = torch.linspace(0.1, 0.9, 32).expand(4, 3, 24, 32).clone()  # brightness grows left -> right
    same = random_crop_scale_brightness(ramp, (1.0, 1.0), 0.0, gen)
    torch.testing.assert_close(same, ramp)  # scale 1, no brightness: identity
    out = random_crop_scale_brightness(ramp, (0.7, 0.9), 0.2, gen)
    assert out.shape == ramp.shape and out.min() >= 0 and out.max() <= 1
    assert (out[..., 1:] >= out[..., :-1] - 1e-6).all()  # still increasing: no horizontal flip
    assert (out[..., 1:] - out[..., :-1]).abs().sum() > 0
    # The crop zooms in: the output covers a narrower range of the ramp than the input (before brightness).
    zoom = random_crop_scale_brightness(ramp, (0.5, 0.5), 0.0, gen)
    assert (zoom[..., -1] - zoom[..., 0]).max() < 0.5 * (ramp[..., -1] - ramp[..., 0]).max() + 0.05


def test_pair_augment_global_batch_equals_its_process_slices():
    cfg = LVTGEncoderConfig()
    key = cfg.tactile_keys[0]
    batch = {key: torch.rand(8, 3, 16, 16, generator=torch.Generator().manual_seed(1))}
    full = PairAugment(AugmentationConfig(), cfg, seed=5)(batch)[key]
    parts = [
        PairAugment(AugmentationConfig(), cfg, seed=5)(
            {key: batch[key][r * 4 : (r + 1) * 4]}, rank=r, world_size=2
        )[key]
        for r in (0, 1)
    ]
    torch.testing.assert_close(torch.cat(parts), full, rtol=0, atol=0)
    off = PairAugment(AugmentationConfig(enable=False), cfg, seed=5)(batch)[key]
    assert torch.equal(off, batch[key])

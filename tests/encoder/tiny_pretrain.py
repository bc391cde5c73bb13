"""Fixtures of the encoder tests: tiny pretraining configs on the shared synthetic dataset.

Everything runs at 16x16 pixels with a small embedding so that a few dozen ResNet-18 steps fit in seconds
on a shared 2-core machine; torch runs single-threaded (oversubscribed threads are ~5x slower there).
"""

import pytest
import torch
from lerobot.configs.default import DatasetConfig
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import ConstantWithWarmupSchedulerConfig

from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.data import AugmentationConfig
from lerobot_lvtg.encoder.evaluation import RetrievalEvalConfig
from lerobot_lvtg.encoder.training import LVTGPretrainConfig, pretrain


@pytest.fixture(autouse=True)
def _single_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def tiny_pretrain_config(dataset, output_dir, **overrides) -> LVTGPretrainConfig:
    """A small but complete `lvtg-pretrain` config on `dataset` (a LeRobotDataset)."""
    encoder = overrides.pop("encoder", None) or LVTGEncoderConfig(
        visual_image_size=(16, 16), tactile_image_size=(16, 16), embed_dim=32
    )
    kwargs = {
        "dataset": DatasetConfig(repo_id=dataset.repo_id, root=str(dataset.root), video_backend="pyav"),
        "encoder": encoder,
        "output_dir": output_dir,
        "steps": 4,
        "batch_size": 8,
        "num_workers": 0,
        "log_freq": 100,
        "save_freq": 2,
        "val_episodes": [4, 5],
        "optimizer": AdamWConfig(lr=1e-3, weight_decay=1e-2),
        "scheduler": ConstantWithWarmupSchedulerConfig(num_warmup_steps=2),
        "eval": RetrievalEvalConfig(enable=False, num_candidates=16),
        "progress_bar": False,
    }
    kwargs.update(overrides)
    return LVTGPretrainConfig(**kwargs)


@pytest.fixture(scope="session")
def trained_run(synthetic_dataset, tmp_path_factory):
    """One short real training run (cached f_v features, RGB not augmented), evaluated on episodes 4-5."""
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("encoder_run") / "run"
    cfg = tiny_pretrain_config(
        synthetic_dataset,
        out,
        steps=100,
        batch_size=16,
        save_freq=0,
        cache_visual_features=True,
        augmentation=AugmentationConfig(visual=False),
        scheduler=ConstantWithWarmupSchedulerConfig(num_warmup_steps=5),
        eval=RetrievalEvalConfig(enable=True, num_candidates=16, seed=0),
    )
    return pretrain(cfg)

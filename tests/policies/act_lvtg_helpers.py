"""Shared builders for the act_lvtg tests: tiny configs and batches from the synthetic dataset's features."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import torch
from lerobot.configs import FeatureType
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot.utils.feature_utils import dataset_to_policy_features
from tiny_act import TINY_ACT

from lerobot_lvtg.datasets.synthetic import (
    FRONT_KEY,
    TACTILE_LEFT_KEY,
    TACTILE_RIGHT_KEY,
    SyntheticLVTGSpec,
    synthetic_features,
)
from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig

TACTILE_KEYS = [TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY]


def policy_features(spec: SyntheticLVTGSpec | None = None, drop: tuple[str, ...] = ()):
    features = dataset_to_policy_features(synthetic_features(spec or SyntheticLVTGSpec()))
    return {k: v for k, v in features.items() if k not in drop}


def with_features(cfg, features):
    cfg.output_features = {k: ft for k, ft in features.items() if ft.type is FeatureType.ACTION}
    cfg.input_features = {k: ft for k, ft in features.items() if ft.type is not FeatureType.ACTION}
    return cfg


def tiny_lvtg_config(features=None, **overrides) -> ACTLVTGConfig:
    return with_features(ACTLVTGConfig(**{**TINY_ACT, **overrides}), features or policy_features())


def tiny_act_config(features) -> ACTConfig:
    return with_features(ACTConfig(**TINY_ACT), features)


def random_batch(batch_size: int = 3, chunk: int = 5, seed: int = 0, spec: SyntheticLVTGSpec | None = None):
    spec = spec or SyntheticLVTGSpec()
    g = torch.Generator().manual_seed(seed)
    th, tw = spec.tactile_size
    rh, rw = spec.rgb_size
    return {
        FRONT_KEY: torch.rand(batch_size, 3, rh, rw, generator=g),
        TACTILE_LEFT_KEY: torch.rand(batch_size, 3, th, tw, generator=g),
        TACTILE_RIGHT_KEY: torch.rand(batch_size, 3, th, tw, generator=g),
        OBS_STATE: torch.randn(batch_size, 7, generator=g),
        ACTION: torch.randn(batch_size, chunk, 7, generator=g),
        "action_is_pad": torch.zeros(batch_size, chunk, dtype=torch.bool),
    }


def unbatched_observation(meta, seed: int = 0) -> dict:
    """One random robot observation with the features of a dataset's metadata: images in [0, 1] (C, H, W),
    a small state, as a robot hands them to LeRobot's preprocessor."""
    g = torch.Generator().manual_seed(seed)
    obs = {}
    for key, ft in meta.features.items():
        if ft["dtype"] in ("image", "video"):
            h, w, c = ft["shape"]
            obs[key] = torch.rand(c, h, w, generator=g)
    obs[OBS_STATE] = torch.randn(meta.features[OBS_STATE]["shape"][0], generator=g) * 0.05
    return obs


REPO_ROOT = Path(__file__).resolve().parents[2]
# The tiny ACT as `lerobot-train` arguments (with the batch and logging every step).
TINY_TRAIN_ARGS = [
    "--policy.dim_model=32",
    "--policy.n_heads=2",
    "--policy.dim_feedforward=64",
    "--policy.latent_dim=8",
    "--policy.chunk_size=5",
    "--policy.n_action_steps=5",
    "--batch_size=4",
    "--log_freq=1",
]


def tiny_raw_train_args(dataset_root: Path) -> list[str]:
    """`lerobot-train` arguments of the tiny raw-mode `act_lvtg` on the synthetic dataset at `dataset_root`
    (offline, no workers), without steps or output folder."""
    return [
        "--policy.type=act_lvtg",
        "--policy.tactile_mode=raw",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.n_vae_encoder_layers=1",
        "--dataset.repo_id=local/lvtg_synthetic",
        f"--dataset.root={dataset_root}",
        "--num_workers=0",
        "--wandb.enable=false",
        *TINY_TRAIN_ARGS,
    ]


def train_env(tmp: Path) -> dict[str, str]:
    """An offline environment for LeRobot commands, with its LeRobot home under `tmp`."""
    return {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "HF_LEROBOT_HOME": str(tmp / "hf_lerobot"),
        "WANDB_MODE": "disabled",
    }


def lerobot_train(args: list[str], tmp: Path) -> subprocess.CompletedProcess:
    """Stock `lerobot-train` in a subprocess; fails the test with its stderr when it fails."""
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_train", *args]
    out = subprocess.run(cmd, capture_output=True, text=True, env=train_env(tmp), cwd=REPO_ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-4000:]
    return out

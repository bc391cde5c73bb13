"""Tiny `act_lvtg` checkpoints with the `lvtg_sim` robot's features, and in-process reference inference."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import torch
from lerobot.configs import FeatureType
from lerobot.policies import make_pre_post_processors
from lerobot.policies.utils import prepare_observation_for_inference
from lerobot.utils.constants import ACTION, OBS_STR
from lerobot.utils.feature_utils import (
    build_dataset_frame,
    dataset_to_policy_features,
    hw_to_dataset_features,
)
from tiny_act import TINY_ACT, TINY_CHUNK

from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT
from lerobot_lvtg.datasets.tactile_calibration import save_dataset_calibrations
from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
from lerobot_lvtg.sim.config_lvtg_sim_robot import SIM_FINGER_CAMERAS
from lerobot_lvtg.sim.fingers import sim_finger_calibration
from lerobot_lvtg.sim.lvtg_sim_robot import ACTION_KEYS

IMAGE_SIZE = 32  # the sim's front camera; tactile frames are the sim's rectified 48x64
RECTIFIED_HW = (48, 64)
RAW_HW = (96, 128)
CHUNK = TINY_CHUNK


def sim_dataset_features(tactile_hw: tuple[int, int] = RECTIFIED_HW) -> dict[str, dict]:
    """The dataset features `lerobot-record` writes for the `lvtg_sim` robot (front 32x32)."""
    hw = {
        **dict.fromkeys(ACTION_KEYS, float),
        "front": (IMAGE_SIZE, IMAGE_SIZE, 3),
        TACTILE_LEFT: (*tactile_hw, 3),
        TACTILE_RIGHT: (*tactile_hw, 3),
    }
    return {
        **hw_to_dataset_features(dict.fromkeys(ACTION_KEYS, float), ACTION),
        **hw_to_dataset_features(hw, OBS_STR, use_video=False),
    }


def _stats(features: dict) -> dict[str, dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(1)
    stats = {}
    for key, ft in features.items():
        if ft.type is FeatureType.VISUAL:
            stats[key] = {"mean": torch.full((3, 1, 1), 0.4), "std": torch.full((3, 1, 1), 0.2)}
        else:
            (dim,) = ft.shape
            stats[key] = {
                "mean": torch.randn(dim, generator=g) * 0.01,
                "std": torch.rand(dim, generator=g) + 0.05,
            }
    return stats


def save_encoder(path: Path) -> Path:
    """A small untrained LVTG encoder for the sim's keys (state of 4), trained-on-enhanced-frames config."""
    from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
    from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder

    torch.manual_seed(0)
    keys = [f"{OBS_STR}.images.{name}" for name in SIM_FINGER_CAMERAS]
    cfg = LVTGEncoderConfig(
        visual_key=f"{OBS_STR}.images.front", tactile_keys=keys, state_dim=len(ACTION_KEYS), embed_dim=16
    )
    encoder = LVTGEncoder(cfg, load_backbone_weights=False)
    encoder.set_normalization(state_mean=torch.zeros(4), state_std=torch.full((4,), 0.1))
    encoder.save_pretrained(path)
    return path


def save_checkpoint(
    path: Path,
    tactile_mode: str = "raw",
    representation: str = "rectified",
    encoder_path: Path | None = None,
    seed: int = 0,
) -> Path:
    """An untrained `act_lvtg` checkpoint (weights, config, pre/post-processors) for the `lvtg_sim` robot.

    Its "training dataset" stores the sim fingers' calibrations with `representation`, so the preprocessor
    gets `lvtg_tactile_enhance` (unless frames are enhanced already) and the frame check records it.
    """
    from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy
    from lerobot_lvtg.policies.act_lvtg.processor_act_lvtg import make_act_lvtg_pre_post_processors

    path = Path(path)
    tactile_hw = RAW_HW if representation == "raw" else RECTIFIED_HW
    features = dataset_to_policy_features(sim_dataset_features(tactile_hw))
    extra = {"tactile_encoder_path": str(encoder_path)} if tactile_mode == "pretrained" else {}
    cfg = ACTLVTGConfig(**TINY_ACT, tactile_mode=tactile_mode, **extra)
    cfg.output_features = {k: ft for k, ft in features.items() if ft.type is FeatureType.ACTION}
    cfg.input_features = {k: ft for k, ft in features.items() if ft.type is not FeatureType.ACTION}
    root = path.parent / f"{path.name}_dataset"
    (root / "meta").mkdir(parents=True)
    calibrations = {name: sim_finger_calibration(finger) for name, finger in SIM_FINGER_CAMERAS.items()}
    save_dataset_calibrations(root, calibrations, dict.fromkeys(calibrations, representation))
    torch.manual_seed(seed)
    policy = ACTLVTGPolicy(cfg)
    stats = _stats(features)
    pre, post = make_act_lvtg_pre_post_processors(
        policy.config, stats, dataset_meta=SimpleNamespace(root=root)
    )
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    return path


def reference_chunk(
    checkpoint: Path,
    raw_observation: dict,
    lerobot_features: dict,
    task: str,
    without_step: type | None = None,
) -> torch.Tensor:
    """(CHUNK, action_dim) actions of the checkpoint on one robot observation, in this process.

    LeRobot's preprocessor -> `predict_action_chunk` -> postprocessor per action, as `predict_action` runs
    them; `without_step` drops one preprocessor step type (to show that it matters).
    """
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies import get_policy_class

    policy_cls = get_policy_class(PreTrainedConfig.from_pretrained(checkpoint).type)
    policy = policy_cls.from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    if without_step is not None:
        pre.steps = [s for s in pre.steps if not isinstance(s, without_step)]
    frame = build_dataset_frame(lerobot_features, raw_observation, prefix=OBS_STR)
    with torch.inference_mode():
        obs = prepare_observation_for_inference(frame, torch.device("cpu"), task, "lvtg_sim")
        chunk = policy.predict_action_chunk(pre(obs))[:, :CHUNK]
        actions = torch.stack([post(chunk[:, i]) for i in range(chunk.shape[1])], dim=1)
    return actions[0]

"""`configs/policy/`: the paper's three variants and their CPU profiles, read by LeRobot's own parser."""

import sys
from pathlib import Path

import pytest
from lerobot.configs import parser
from lerobot.configs.train import TrainPipelineConfig

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "policy"
VARIANTS = ("none", "raw", "pretrained")  # the file names follow `tactile_mode`


@parser.wrap()
def _parse(cfg: TrainPipelineConfig) -> TrainPipelineConfig:
    return cfg


def _load(monkeypatch, name: str, *extra: str) -> TrainPipelineConfig:
    # Exactly what `lerobot-train --config_path=... --dataset.repo_id=...` parses (parser.wrap, sys.argv).
    argv = ["lerobot-train", f"--config_path={CONFIG_DIR / name}", "--dataset.repo_id=local/x", *extra]
    monkeypatch.setattr(sys, "argv", argv)
    return _parse()


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_paper_variant_has_the_papers_hyperparameters(monkeypatch, variant):
    cfg = _load(monkeypatch, f"act_lvtg_{variant}.json", "--policy.tactile_encoder_path=outputs/encoder")
    p = cfg.policy
    assert p.type == "act_lvtg" and p.tactile_mode == variant
    # Training-details table of the paper: H=48, hidden 512, lr 4e-5, wd 1e-4, batch 64, beta 10, 640x480.
    assert (p.chunk_size, p.n_action_steps, p.dim_model) == (48, 48, 512)
    assert (p.optimizer_lr, p.optimizer_lr_backbone, p.optimizer_weight_decay) == (4e-5, 4e-5, 1e-4)
    assert (cfg.batch_size, p.kl_weight, p.input_image_size) == (64, 10.0, [480, 640])
    # Offline-safe: no ImageNet download, no Hub push.
    assert p.pretrained_backbone_weights is None and p.push_to_hub is False


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_cpu_profile_is_small_and_cli_overridable(monkeypatch, variant):
    cfg = _load(monkeypatch, f"act_lvtg_{variant}_cpu.json", "--steps=7", "--policy.tactile_encoder_path=enc")
    p = cfg.policy
    assert p.tactile_mode == variant and p.device == "cpu"
    assert p.dim_model <= 64 and p.n_encoder_layers == 1 and cfg.num_workers == 0
    assert cfg.steps == 7  # the command line wins over the file
    # Reactive execution: a fresh chunk every control step, ensembled (ACT's temporal ensembling).
    assert (p.temporal_ensemble_coeff, p.n_action_steps, p.chunk_size) == (0.01, 1, 20)
    assert p.reactive_action_joints == ["gripper"]  # the grip acts on the newest chunk alone
    # Inside a 40 ms control period on 2 cores: the frozen encoder's trunks in int8 (pretrained only).
    assert p.inference_int8_encoder == ("all" if variant == "pretrained" else "off")


def test_training_preset_is_acts_adamw_with_the_fused_kernel(monkeypatch):
    import torch
    from lerobot.optim.optimizers import AdamWConfig

    from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import FusedAdamWConfig

    cfg = _load(monkeypatch, "act_lvtg_raw_cpu.json")
    cfg.validate()  # fills cfg.optimizer from the policy's preset, as lerobot-train does
    p = cfg.policy
    assert isinstance(cfg.optimizer, FusedAdamWConfig) and cfg.optimizer.type == "adamw_fused"
    assert (cfg.optimizer.lr, cfg.optimizer.weight_decay) == (p.optimizer_lr, p.optimizer_weight_decay)
    # Switched off: exactly ACT's own preset.
    p.optimizer_fused = False
    assert type(p.get_optimizer_preset()) is AdamWConfig

    # Same update as LeRobot's (for-loop) AdamW, to float rounding, over a few steps of random gradients.
    torch.manual_seed(0)
    params = [torch.nn.Parameter(torch.randn(7, 5)), torch.nn.Parameter(torch.randn(3))]
    twins = [torch.nn.Parameter(q.detach().clone()) for q in params]
    fused = FusedAdamWConfig(lr=1e-2, weight_decay=1e-2).build(params)
    plain = AdamWConfig(lr=1e-2, weight_decay=1e-2).build(twins)
    assert fused.defaults["fused"] is True and not plain.defaults.get("fused")
    for _ in range(5):
        for a, b in zip(params, twins, strict=True):
            a.grad = torch.randn_like(a)
            b.grad = a.grad.clone()
        fused.step()
        plain.step()
    for a, b in zip(params, twins, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)

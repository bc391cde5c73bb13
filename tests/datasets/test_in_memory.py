"""`InMemoryLeRobotDataset` and `lvtg-train`: the same samples as `LeRobotDataset`, the same training."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE
from safetensors.torch import load_file

from lerobot_lvtg.datasets.in_memory import InMemoryLeRobotDataset, wrap_in_memory
from lerobot_lvtg.datasets.synthetic import FRONT_KEY, TACTILE_LEFT_KEY

REPO_ROOT = Path(__file__).resolve().parents[2]


def _assert_same_item(expected: dict, got: dict, where: str) -> None:
    assert expected.keys() == got.keys(), f"{where}: keys differ: {expected.keys() ^ got.keys()}"
    for key, value in expected.items():
        if isinstance(value, torch.Tensor):
            assert got[key].dtype == value.dtype and got[key].shape == value.shape, f"{where}: {key}"
            assert torch.equal(got[key], value), f"{where}: {key} differs"
        else:
            assert got[key] == value, f"{where}: {key}"


@pytest.mark.parametrize("transform", [None, lambda image: image.flip(-1) * 0.5])
def test_every_frame_equals_lerobot_dataset(synthetic_dataset, transform):
    fps = synthetic_dataset.fps
    disk = LeRobotDataset(
        synthetic_dataset.repo_id,
        root=synthetic_dataset.root,
        episodes=[1, 3, 4],  # a filtered dataset: rows and absolute indices differ
        delta_timestamps={
            ACTION: [i / fps for i in range(6)],
            OBS_STATE: [-2 / fps, 0.0],
            TACTILE_LEFT_KEY: [-1 / fps, 0.0],
        },  # fmt: skip
        image_transforms=transform,
    )
    memory = InMemoryLeRobotDataset(disk)
    assert len(memory) == len(disk) == 3 * 40
    assert memory.meta is disk.meta and memory.episodes == [1, 3, 4]
    for i in range(len(disk)):
        _assert_same_item(disk[i], memory[i], f"frame {i}")
    # The RGB video and the PNG tactile frames are held as uint8 (exact), not float.
    assert {FRONT_KEY, TACTILE_LEFT_KEY} <= memory._uint8_images


def test_wrap_leaves_other_datasets_alone():
    assert wrap_in_memory(None) is None
    other = torch.utils.data.TensorDataset(torch.zeros(2))
    assert wrap_in_memory(other) is other


def _train(module: str, out: Path, dataset) -> Path:
    cmd = [
        sys.executable, "-m", module, "--policy.type=act_lvtg", "--policy.tactile_mode=raw",
        "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
        "--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64", "--policy.latent_dim=8",
        "--policy.chunk_size=5", "--policy.n_action_steps=5", "--policy.relative_action_joints=[gripper]",
        f"--dataset.repo_id={dataset.repo_id}", f"--dataset.root={dataset.root}", "--dataset.episodes=[0,2,5]",
        "--batch_size=4", "--steps=3", "--save_freq=3", "--num_workers=0", "--seed=7", "--wandb.enable=false",
        f"--output_dir={out}",
    ]  # fmt: skip
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO_ROOT, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    return out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"


def test_lvtg_train_trains_exactly_like_lerobot_train(synthetic_dataset, tmp_path):
    """Three steps from the same seed: identical batches give bit-identical weights."""
    stock = load_file(_train("lerobot.scripts.lerobot_train", tmp_path / "stock", synthetic_dataset))
    memory = load_file(_train("lerobot_lvtg.scripts.lvtg_train", tmp_path / "memory", synthetic_dataset))
    assert stock.keys() == memory.keys()
    for key, value in stock.items():
        assert torch.equal(memory[key], value), key

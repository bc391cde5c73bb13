"""Executed-command noise of the scripted demonstrators: the env executes command + noise, the data records
the command."""

import json

import numpy as np
import pytest

from lerobot_lvtg.sim.action_noise import ActionNoise
from lerobot_lvtg.sim.constants import STATE_NAMES
from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.rollout import run_episode


def test_noise_is_the_ar1_process_of_its_std_and_correlation():
    noise = ActionNoise({"hand_x": 0.003, "gripper": 0.0002}, correlation=0.8)
    samples = noise.samples(seed=5)
    x = np.stack([next(samples) for _ in range(40_000)])
    # Stationary std = `std`, lag-1 autocorrelation = rho; dimensions left out stay exactly 0.
    np.testing.assert_allclose(x.std(axis=0)[[0, 3]], [0.003, 0.0002], rtol=0.05)
    for dim in (0, 3):
        assert np.corrcoef(x[1:, dim], x[:-1, dim])[0, 1] == pytest.approx(0.8, abs=0.02)
    assert not x[:, 1].any() and not x[:, 2].any()
    # The same episode seed gives the same noise; another seed other noise.
    again = noise.samples(seed=5)
    np.testing.assert_array_equal(x[:50], np.stack([next(again) for _ in range(50)]))
    other = noise.samples(seed=6)
    assert not np.allclose(x[:50], np.stack([next(other) for _ in range(50)]))


def test_white_noise_has_no_memory():
    samples = ActionNoise({"hand_z": 0.001}, correlation=0.0).samples(seed=0)
    z = np.array([next(samples)[2] for _ in range(20_000)])
    assert abs(np.corrcoef(z[1:], z[:-1])[0, 1]) < 0.03


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"std": {"x": 0.001}}, "hand_x"),
        ({"std": {"gripper": -0.001}}, "values must be >= 0"),
        ({"std": {"gripper": float("nan")}}, "values must be >= 0"),
        ({"std": {}, "correlation": 1.0}, "action_noise_correlation"),
    ],
)
def test_bad_noise_settings_are_refused_with_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ActionNoise(**kwargs)


def test_the_env_executes_command_plus_noise_and_the_frames_record_the_command():
    noise = ActionNoise(dict.fromkeys(STATE_NAMES[:3], 0.002) | {"gripper": 0.0001})
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        trace: list[dict] = []
        result, frames = run_episode(env, "expert", 11, record=True, trace=trace, action_noise=noise)
        _, clean = run_episode(env, "expert", 11, record=True)
        _, zero = run_episode(env, "expert", 11, record=True, action_noise=ActionNoise())
    finally:
        env.close()
    executed = np.array([r["action"] for r in trace])
    samples = noise.samples(11)
    expected_noise = np.stack([next(samples) for _ in range(len(executed))])
    np.testing.assert_allclose(executed - frames["action"], expected_noise, atol=1e-6)  # float32 commands
    # The noise moved the hand, so the states (and the expert's commands, which read touch) differ.
    n = min(len(frames["agent_pos"]), len(clean["agent_pos"]))
    assert np.abs(frames["agent_pos"][:n] - clean["agent_pos"][:n]).max() > 1e-3
    # The reach is scripted from the object's position alone: commands equal the clean episode's there.
    np.testing.assert_array_equal(frames["action"][:15], clean["action"][:15])
    # Zero noise is the clean episode, frame for frame.
    np.testing.assert_array_equal(zero["action"], clean["action"])
    np.testing.assert_array_equal(zero["agent_pos"], clean["agent_pos"])
    assert result.steps == len(frames["action"])


def test_generated_dataset_records_the_commands_of_the_noisy_episode(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import ACTION, OBS_STATE

    from lerobot_lvtg.scripts.lvtg_sim_generate import SimGenerateConfig, generate
    from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig

    std = {"hand_x": 0.003, "hand_z": 0.003, "gripper": 0.00015}
    cfg = SimGenerateConfig(
        env=LVTGSimEnvConfig(task="fragile_grasp", image_size=32), seed=21, num_workers=1,
        action_noise_std=std, action_noise_correlation=0.7,
    )  # fmt: skip
    cfg.dataset.root, cfg.dataset.repo_id, cfg.dataset.num_episodes = str(tmp_path / "ds"), "local/noisy", 1
    root = generate(cfg)
    dataset = LeRobotDataset("local/noisy", root=root)
    (made,) = [
        json.loads(line) for line in (root / "meta" / "lvtg_sim_episodes.jsonl").read_text().splitlines()
    ]
    assert (made["controller"], made["action_noise_std"], made["action_noise_correlation"]) == (
        "expert",
        std,
        0.7,
    )
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        _, frames = run_episode(env, "expert", 21, record=True, action_noise=ActionNoise(std, 0.7))
    finally:
        env.close()
    stored = dataset.hf_dataset.with_format("numpy")
    np.testing.assert_allclose(np.stack(stored[ACTION]), frames["action"], atol=1e-6)
    np.testing.assert_allclose(np.stack(stored[OBS_STATE]), frames["agent_pos"], atol=1e-6)

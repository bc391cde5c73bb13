"""The sim inside stock LeRobot: `make_env`, the dataset generator, `record` with the sim robot + expert
teleop, and `lerobot-train` -> `lerobot-eval` / `lvtg-sim-eval` on a tiny `act_lvtg` checkpoint."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env

from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations
from lerobot_lvtg.scripts.lvtg_sim_generate import GenerateDatasetConfig, SimGenerateConfig, generate
from lerobot_lvtg.sim.configuration_lvtg_sim import SIM_TASK_EPISODE_LENGTH, LVTGSimEnvConfig
from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.fingers import sim_finger_calibration
from lerobot_lvtg.sim.rollout import run_episode
from lerobot_lvtg.sim.tasks import TASKS

REPO_ROOT = Path(__file__).resolve().parents[2]


def test_env_config_is_registered_and_validates():
    cfg = EnvConfig.get_choice_class("lvtg_sim")(task="pour", tactile="raw")
    assert cfg.type == "lvtg_sim" and cfg.fps == 25
    assert cfg.features["pixels/tactile_left"].shape == (96, 128, 3)
    assert cfg.features_map["pixels/tactile_right"] == "observation.images.tactile_right"
    assert set(SIM_TASK_EPISODE_LENGTH) == set(TASKS)
    with pytest.raises(ValueError, match="`task` must be one of"):
        LVTGSimEnvConfig(task="stack")
    with pytest.raises(ValueError, match="fps"):
        LVTGSimEnvConfig(fps=30)


def test_lerobot_make_env_builds_working_async_vector_envs():
    """Two forkserver workers, as `lerobot-eval --eval.batch_size=2` builds them: each registers the gym ids
    and creates its own renderer."""
    envs = make_env(LVTGSimEnvConfig(task="wipe", image_size=32), n_envs=2, use_async_envs=True)
    vec = envs["lvtg_sim"][0]
    try:
        obs, _ = vec.reset(seed=[0, 1])
        assert obs["pixels"]["front"].shape == (2, 32, 32, 3) and obs["agent_pos"].shape == (2, 4)
        assert list(vec.call("_max_episode_steps")) == [SIM_TASK_EPISODE_LENGTH["wipe"]] * 2
        assert list(vec.call("task_description"))[0] == TASKS["wipe"].description
        obs, reward, terminated, truncated, info = vec.step(obs["agent_pos"])
        assert "is_success" in info and obs["pixels"]["tactile_left"].shape == (2, 48, 64, 3)
        assert not np.array_equal(obs["pixels"]["front"][0], obs["pixels"]["front"][1])  # different seeds
    finally:
        vec.close()


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("lvtg_sim_gen") / "fragile"
    cfg = SimGenerateConfig(
        env=LVTGSimEnvConfig(task="fragile_grasp", image_size=32),
        dataset=GenerateDatasetConfig(repo_id="local/lvtg_sim_test", root=str(root), num_episodes=2),
        num_workers=2, seed=40,
    )  # fmt: skip
    generate(cfg)
    return root


def test_generator_writes_a_lerobot_dataset_with_calibrations(sim_dataset):
    ds = LeRobotDataset("local/lvtg_sim_test", root=sim_dataset)
    assert ds.meta.total_episodes == 2
    assert ds.meta.features["observation.images.front"]["dtype"] == "video"
    assert ds.meta.features["observation.images.tactile_left"]["dtype"] == "image"  # lossless
    # Frames equal a direct replay of the same seed (the writer loses nothing on the tactile side).
    env = LVTGSimEnv("fragile_grasp", image_size=32)
    result, frames = run_episode(env, "expert", seed=40, record=True)
    env.close()
    assert ds.meta.episodes["length"][0] == result.steps
    item = ds[5]
    np.testing.assert_allclose(item["observation.state"].numpy(), frames["agent_pos"][5], atol=1e-6)
    np.testing.assert_allclose(item["action"].numpy(), frames["action"][5], atol=1e-6)
    tactile = (item["observation.images.tactile_left"].numpy().transpose(1, 2, 0) * 255).round()
    np.testing.assert_array_equal(tactile.astype(np.uint8), frames["pixels"]["tactile_left"][5])
    cals = load_dataset_calibrations(sim_dataset)
    assert set(cals) == {"tactile_left", "tactile_right"}
    for cam, finger in (("tactile_left", "left"), ("tactile_right", "right")):
        stored, shipped = cals[cam], sim_finger_calibration(finger)
        np.testing.assert_array_equal(stored.camera_matrix, shipped.camera_matrix)
        np.testing.assert_array_equal(stored.roi_corners, shipped.roi_corners)
        np.testing.assert_array_equal(stored.reference, shipped.reference)
    outcomes = [
        json.loads(line)
        for line in (sim_dataset / "meta" / "lvtg_sim_episodes.jsonl").read_text().splitlines()
    ]
    assert [o["seed"] for o in outcomes] == [40, 41] and outcomes[0]["success"] == result.success
    with pytest.raises(FileExistsError, match="already exists"):
        generate(SimGenerateConfig(dataset=GenerateDatasetConfig(root=str(sim_dataset), num_episodes=1)))


def test_lerobot_record_with_sim_robot_and_expert_teleop(tmp_path):
    from lerobot.scripts.lerobot_record import DatasetRecordConfig, RecordConfig, record

    from lerobot_lvtg.sim.config_lvtg_sim_expert import LVTGSimExpertConfig
    from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig

    cfg = RecordConfig(
        robot=LVTGSimRobotConfig(id="rec", task="fragile_grasp", image_size=32, calibration_dir=tmp_path / "c"),
        teleop=LVTGSimExpertConfig(id="rec", calibration_dir=tmp_path / "c"),
        dataset=DatasetRecordConfig(
            repo_id="local/lvtg_sim_record", single_task="grasp", root=tmp_path / "rec", num_episodes=1,
            episode_time_s=1.2, reset_time_s=0, push_to_hub=False, fps=25, video=False,
        ),
        play_sounds=False,
    )  # fmt: skip
    ds = record(cfg)
    assert ds.meta.total_episodes == 1 and ds.meta.total_frames >= 10  # real-time paced: 30 when idle
    assert ds.meta.features["observation.state"]["names"] == [
        "hand_x.pos",
        "hand_y.pos",
        "hand_z.pos",
        "gripper.pos",
    ]
    # The teleop drove the sim's expert: the recorded actions are its reach towards the object.
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    _, frames = run_episode(env, "expert", seed=0, record=True)
    n = min(ds.meta.total_frames, 15)
    recorded = np.stack([ds[i]["action"].numpy() for i in range(n)])
    np.testing.assert_allclose(recorded[:, :2], frames["action"][:n, :2], atol=1e-5)
    assert ds.meta.features["observation.images.tactile_left"]["shape"][:2] == (48, 64)


def _run(cmd, tmp):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(tmp / "hf"), "WANDB_MODE": "disabled"}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO_ROOT, timeout=400)
    assert out.returncode == 0, out.stderr[-4000:]
    return out


@pytest.mark.slow
def test_lerobot_eval_runs_a_tiny_act_lvtg_checkpoint(sim_dataset, tmp_path):
    run_dir = tmp_path / "train"
    _run([sys.executable, "-m", "lerobot.scripts.lerobot_train", "--policy.type=act_lvtg",
          "--policy.tactile_mode=raw", "--policy.device=cpu", "--policy.push_to_hub=false",
          "--policy.pretrained_backbone_weights=null", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
          "--policy.n_vae_encoder_layers=1", "--policy.dim_model=32", "--policy.n_heads=2",
          "--policy.dim_feedforward=64", "--policy.latent_dim=8", "--policy.chunk_size=5",
          "--policy.n_action_steps=5", "--dataset.repo_id=local/lvtg_sim_test", f"--dataset.root={sim_dataset}",
          "--num_workers=0", "--batch_size=2", "--steps=2", "--save_freq=2", "--wandb.enable=false",
          f"--output_dir={run_dir}"], tmp_path)  # fmt: skip
    ckpt = run_dir / "checkpoints" / "last" / "pretrained_model"
    eval_dir = tmp_path / "eval"
    _run([sys.executable, "-m", "lerobot.scripts.lerobot_eval", f"--policy.path={ckpt}", "--policy.device=cpu",
          "--env.type=lvtg_sim", "--env.task=fragile_grasp", "--env.image_size=32", "--env.episode_length=20",
          "--eval.n_episodes=2", "--eval.batch_size=1", "--eval.use_async_envs=false",
          f"--output_dir={eval_dir}"], tmp_path)  # fmt: skip
    info = json.loads((eval_dir / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    out_json = tmp_path / "sim_eval.json"
    _run([sys.executable, "-m", "lerobot_lvtg.scripts.lvtg_sim_eval", f"--policy.path={ckpt}",
          "--policy.device=cpu", "--env.task=fragile_grasp", "--env.image_size=32", "--env.episode_length=20",
          "--n_episodes=2", f"--output_path={out_json}"], tmp_path)  # fmt: skip
    metrics = json.loads(out_json.read_text())
    assert metrics["episodes"] == 2 and len(metrics["per_episode"]) == 2
    assert {"completion_rate", "duration_s", "slip_count", "damage_count", "efficiency"} <= set(metrics)


def test_teleop_without_its_robot_names_the_id(tmp_path):
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.teleoperators.utils import make_teleoperator_from_config

    from lerobot_lvtg.sim.config_lvtg_sim_expert import LVTGSimExpertConfig
    from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig

    teleop = make_teleoperator_from_config(LVTGSimExpertConfig(id="lonely", calibration_dir=tmp_path))
    teleop.connect()
    with pytest.raises(RuntimeError, match="'lonely'"):
        teleop.get_action()
    robot = make_robot_from_config(LVTGSimRobotConfig(id="lonely", task="wipe", calibration_dir=tmp_path))
    robot.connect()
    try:
        action = teleop.get_action()
        assert set(action) == set(robot.action_features)
        with pytest.raises(ValueError, match="missing"):
            robot.send_action({"hand_x.pos": 0.0})
        twin = make_robot_from_config(LVTGSimRobotConfig(id="lonely", calibration_dir=tmp_path))
        with pytest.raises(RuntimeError, match="already connected"):
            twin.connect()
    finally:
        robot.disconnect()
        teleop.disconnect()

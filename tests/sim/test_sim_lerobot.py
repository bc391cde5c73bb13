"""The sim inside stock LeRobot: `make_env`, the dataset generator, `record` with the sim robot + expert
teleop, and `lerobot-train` -> `lerobot-eval` / `lvtg-sim-eval` on a tiny `act_lvtg` checkpoint."""

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env
from lerobot.utils.constants import OBS_IMAGES

from lerobot_lvtg.cameras.lvtg import LVTGCamera, LVTGCameraConfig
from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT
from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations
from lerobot_lvtg.scripts.lvtg_sim_generate import GenerateDatasetConfig, SimGenerateConfig, generate
from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig, sim_tactile_camera, sim_tactile_cameras
from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig
from lerobot_lvtg.sim.constants import SIM_CALIBRATION_DIR, SIM_TASK_EPISODE_LENGTH
from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.fingers import sim_finger_calibration
from lerobot_lvtg.sim.rollout import run_episode
from lerobot_lvtg.sim.tasks import TASKS
from lerobot_lvtg.tactile.enhance import enhance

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


def _robot_frames(config, steps: int) -> tuple[list[dict], list[np.ndarray]]:
    """Observations of the sim robot over `steps` steps of a fixed action sequence, and those actions."""
    from lerobot.robots.utils import make_robot_from_config

    from lerobot_lvtg.sim.lvtg_sim_robot import ACTION_KEYS

    robot = make_robot_from_config(config)
    robot.connect()
    observations, actions = [], []
    try:
        assert all(type(cam) is LVTGCamera and cam.is_connected for cam in robot.cameras.values())
        rng = np.random.default_rng(7)
        for _ in range(steps):
            obs = robot.get_observation()
            observations.append(obs)
            # Wander a little around the current state: the frames change from step to step.
            state = np.array([obs[k] for k in ACTION_KEYS], np.float32)
            action = state + rng.normal(0, 3e-3, 4).astype(np.float32)
            actions.append(action)
            robot.send_action(dict(zip(ACTION_KEYS, action.tolist(), strict=True)))
    finally:
        robot.disconnect()
    assert not any(cam.is_connected for cam in robot.cameras.values())
    return observations, actions


def test_sim_robot_tactile_frames_come_through_lvtg_cameras(tmp_path):
    """The robot's tactile observations are its `lvtg` cameras' output on the sim's raw frames: equal to the
    env's own rectified frames (`tactile="rectified"`), and to `enhance` of them for output=enhanced."""
    cameras = {
        TACTILE_LEFT: sim_tactile_camera("left", "enhanced"),
        TACTILE_RIGHT: sim_tactile_camera("right"),
    }
    config = LVTGSimRobotConfig(id="cams", task="wipe", image_size=32, seed=3, cameras=cameras,
                                calibration_dir=tmp_path)  # fmt: skip
    observations, actions = _robot_frames(config, steps=6)
    again, _ = _robot_frames(config, steps=6)  # deterministic under the seed
    other, _ = _robot_frames(replace(config, seed=4), steps=1)
    left = sim_finger_calibration("left")
    env = LVTGSimEnv("wipe", image_size=32, tactile="rectified")
    try:
        expected, _ = env.reset(seed=3)
        for t, (obs, action) in enumerate(zip(observations, actions, strict=True)):
            pixels = expected["pixels"]
            np.testing.assert_array_equal(obs["tactile_right"], pixels["tactile_right"], err_msg=f"step {t}")
            np.testing.assert_array_equal(
                obs["tactile_left"],
                enhance(pixels["tactile_left"], left.reference, left.alpha, left.gain),
                err_msg=f"step {t}",
            )
            np.testing.assert_array_equal(obs["front"], pixels["front"])
            np.testing.assert_array_equal(obs["tactile_right"], again[t]["tactile_right"])
            expected, *_ = env.step(action)
    finally:
        env.close()
    # The sensor noise depends on the seed; the frames change over the steps.
    assert not np.array_equal(observations[0]["tactile_right"], other[0]["tactile_right"])
    assert not np.array_equal(observations[0]["tactile_right"], observations[-1]["tactile_right"])
    # output=raw: the sim's raw finger frames, through the camera's colour conversion and size check only.
    raw, _ = _robot_frames(
        replace(config, cameras={TACTILE_LEFT: sim_tactile_camera("left", "raw")}), steps=2
    )
    assert set(raw[0]) & {TACTILE_LEFT, TACTILE_RIGHT} == {TACTILE_LEFT}
    env = LVTGSimEnv("wipe", image_size=32, tactile="raw")
    try:
        expected, _ = env.reset(seed=3)
        for t, obs in enumerate(raw):
            assert obs[TACTILE_LEFT].shape == (96, 128, 3)
            np.testing.assert_array_equal(
                obs[TACTILE_LEFT], expected["pixels"][TACTILE_LEFT], err_msg=f"step {t}"
            )
            expected, *_ = env.step(actions[t])
    finally:
        env.close()


def test_sim_robot_config_reports_camera_sizes_and_rejects_bad_cameras(tmp_path):
    from lerobot.robots.utils import make_robot_from_config

    cameras = {
        TACTILE_LEFT: sim_tactile_camera("left", "raw"),
        TACTILE_RIGHT: sim_tactile_camera("right", "enhanced"),
    }
    config = LVTGSimRobotConfig(
        id="sizes", image_size=32, wrist=True, calibration_dir=tmp_path, cameras=cameras
    )
    robot = make_robot_from_config(config)
    features = robot.observation_features
    assert features["front"] == features["wrist"] == (32, 32, 3)
    assert features[TACTILE_LEFT] == (96, 128, 3) and features[TACTILE_RIGHT] == (48, 64, 3)
    assert set(robot.cameras) == {TACTILE_LEFT, TACTILE_RIGHT}  # the RGB cameras are the sim's own
    assert {n: (c.output, c.index_or_path) for n, c in LVTGSimRobotConfig().cameras.items()} == {
        TACTILE_LEFT: ("rectified", "push://lvtg_sim/tactile_left"),
        TACTILE_RIGHT: ("rectified", "push://lvtg_sim/tactile_right"),
    }
    assert {c.output for c in sim_tactile_cameras("raw").values()} == {"raw"}
    folder = LVTGCameraConfig(index_or_path=tmp_path, fps=25, width=128, height=96, output="raw")
    small = replace(sim_tactile_camera("left"), width=64, height=48)
    bad = [
        ({"front": folder}, "the sim's fingers are ['tactile_left', 'tactile_right']"),
        ({TACTILE_LEFT: folder}, "must be an `lvtg` camera with index_or_path 'push://<name>'"),
        ({TACTILE_LEFT: small}, "set width=128, height=96"),
        ({TACTILE_LEFT: sim_tactile_camera("left"), TACTILE_RIGHT: sim_tactile_camera("left")},
         "use the same source push://lvtg_sim/tactile_left"),
    ]  # fmt: skip
    for cameras, message in bad:
        with pytest.raises(ValueError) as e:
            LVTGSimRobotConfig(cameras=cameras)
        assert message in str(e.value)


def _stored_image(item: dict, cam: str) -> np.ndarray:
    """A dataset image (float CHW in [0, 1]) back as the uint8 HWC frame that was written (PNG: lossless)."""
    return (item[f"{OBS_IMAGES}.{cam}"].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)


def _record_args(tmp_path, name: str, *extra: str) -> list[str]:
    """`lerobot-record` arguments for the sim robot + expert, as on the command line."""
    return [
        "--robot.type=lvtg_sim", "--robot.id=rec", "--robot.task=fragile_grasp", "--robot.image_size=32",
        f"--robot.calibration_dir={tmp_path / 'c'}", "--teleop.type=lvtg_sim_scripted", "--teleop.id=rec",
        f"--teleop.calibration_dir={tmp_path / 'c'}", f"--dataset.repo_id=local/{name}",
        "--dataset.single_task=grasp", f"--dataset.root={tmp_path / name}", "--dataset.num_episodes=1",
        "--dataset.reset_time_s=0", "--dataset.push_to_hub=false", "--dataset.fps=25", "--play_sounds=false",
        *extra,
    ]  # fmt: skip


def test_lerobot_record_with_sim_robot_and_expert_teleop(tmp_path):
    """Stock `lerobot-record` (its CLI parsed by draccus, then `record()`), with the left finger's `lvtg`
    camera set to output=enhanced from the command line as the README shows."""
    import draccus
    from lerobot.scripts.lerobot_record import RecordConfig, record

    cameras = (
        "{tactile_left: {type: lvtg, index_or_path: push://lvtg_sim/tactile_left, width: 128, height: 96, "
        f"fps: 25, output: enhanced, calibration_path: {SIM_CALIBRATION_DIR / 'left.json'}}}, "
        "tactile_right: {type: lvtg, index_or_path: push://lvtg_sim/tactile_right, width: 128, height: 96, "
        f"fps: 25, calibration_path: {SIM_CALIBRATION_DIR / 'right.json'}}}}}"
    )
    cfg = draccus.parse(
        RecordConfig,
        args=_record_args(tmp_path, "rec", f"--robot.cameras={cameras}", "--dataset.episode_time_s=1.2",
                          "--dataset.video=false"),
    )  # fmt: skip
    assert cfg.robot.cameras["tactile_left"].output == "enhanced"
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
    for cam in ("tactile_left", "tactile_right"):
        assert ds.meta.features[f"observation.images.{cam}"]["shape"][:2] == (48, 64)
    # The stored tactile frames are the lvtg cameras' output: replaying the recorded actions in the env
    # (rectified frames) and enhancing the left one directly gives them bit-exactly.
    left = sim_finger_calibration("left")
    replay = LVTGSimEnv("fragile_grasp", image_size=32, tactile="rectified")
    try:
        obs, _ = replay.reset(seed=0)
        for i in range(n):
            item = ds[i]
            stored = {cam: _stored_image(item, cam) for cam in (TACTILE_LEFT, TACTILE_RIGHT)}
            np.testing.assert_array_equal(stored[TACTILE_RIGHT], obs["pixels"][TACTILE_RIGHT], err_msg=f"{i}")
            np.testing.assert_array_equal(
                stored["tactile_left"],
                enhance(obs["pixels"]["tactile_left"], left.reference, left.alpha, left.gain),
                err_msg=f"frame {i}",
            )
            obs, *_ = replay.step(item["action"].numpy())
    finally:
        replay.close()


def test_lvtg_record_stores_the_sim_fingers_losslessly_with_their_calibrations(tmp_path):
    """`lvtg-record` finds the sim robot's `lvtg` cameras like a real robot's: PNG tactile frames next to
    the video front camera, and the shipped calibrations in the dataset meta."""
    import draccus
    from lerobot.scripts.lerobot_record import RecordConfig

    from lerobot_lvtg.datasets.recording import RECORDING_FILE, record_with_lvtg

    cfg = draccus.parse(
        RecordConfig,
        args=_record_args(tmp_path, "lvtg", "--dataset.episode_time_s=0.4", "--dataset.video=true"),
    )
    ds = record_with_lvtg(cfg)
    features = ds.meta.features
    assert features["observation.images.front"]["dtype"] == "video"
    assert features["observation.images.tactile_left"]["dtype"] == "image"
    assert features["observation.images.tactile_right"]["dtype"] == "image"
    cals = load_dataset_calibrations(tmp_path / "lvtg")
    for cam, finger in (("tactile_left", "left"), ("tactile_right", "right")):
        stored, shipped = cals[cam], sim_finger_calibration(finger)
        np.testing.assert_array_equal(stored.camera_matrix, shipped.camera_matrix)
        np.testing.assert_array_equal(stored.roi_corners, shipped.roi_corners)
        np.testing.assert_array_equal(stored.reference, shipped.reference)
    recording = json.loads((tmp_path / "lvtg" / "meta" / RECORDING_FILE).read_text())
    assert {c: e["output"] for c, e in recording["cameras"].items()} == {
        "tactile_left": "rectified",
        "tactile_right": "rectified",
    }


def _run(cmd, tmp):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(tmp / "hf"), "WANDB_MODE": "disabled"}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO_ROOT, timeout=400)
    assert out.returncode == 0, out.stderr[-4000:]
    return out


@pytest.mark.slow
def test_lerobot_eval_runs_a_checkpoint_with_the_cpu_profiles_reactive_execution(sim_dataset, tmp_path):
    """A checkpoint trained from `configs/policy/act_lvtg_raw_cpu.json` carries temporal ensembling; LeRobot's
    `lerobot-eval` and `lvtg-sim-eval` run it that way (a new chunk every control step), with state-relative
    gripper targets converted back to absolute ones."""
    run_dir = tmp_path / "train"
    _run([sys.executable, "-m", "lerobot.scripts.lerobot_train",
          f"--config_path={REPO_ROOT / 'configs' / 'policy' / 'act_lvtg_raw_cpu.json'}",
          "--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64", "--policy.latent_dim=8",
          '--policy.relative_action_joints=["gripper"]',
          "--dataset.repo_id=local/lvtg_sim_test", f"--dataset.root={sim_dataset}",
          "--batch_size=2", "--steps=2", "--save_freq=2", f"--output_dir={run_dir}"], tmp_path)  # fmt: skip
    ckpt = run_dir / "checkpoints" / "last" / "pretrained_model"
    saved = json.loads((ckpt / "config.json").read_text())
    assert (saved["temporal_ensemble_coeff"], saved["n_action_steps"]) == (0.01, 1)
    assert saved["relative_action_joints"] == ["gripper"]
    assert saved["reactive_action_joints"] == ["gripper"]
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
    assert {"completion_rate", "completion_ci95", "duration_s", "slip_count", "damage_count"} <= set(metrics)
    # One select_action latency per control step of every episode.
    latency = metrics["select_action_latency_ms"]
    assert latency["calls"] == sum(e["steps"] for e in metrics["per_episode"])
    assert 0 < latency["median"] <= latency["p90"] <= latency["max"]
    # In process, the same evaluation: one chunk is predicted per control step, and ensembled.
    from lerobot.configs.policies import PreTrainedConfig

    from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy
    from lerobot_lvtg.scripts.lvtg_sim_eval import SimEvalConfig, evaluate_policy

    policy_cfg = PreTrainedConfig.from_pretrained(ckpt)
    policy_cfg.pretrained_path = ckpt
    cfg = SimEvalConfig(
        env=LVTGSimEnvConfig(task="fragile_grasp", image_size=32, episode_length=20), n_episodes=1
    )
    cfg.policy, cfg.controller = policy_cfg, "policy"
    calls = []
    original = ACTLVTGPolicy.predict_action_chunk
    ensembled = []

    def counting(self, batch):
        calls.append(1)
        ensembled.append(getattr(self, "temporal_ensembler", None) is not None and self.reactive_dims == [3])
        return original(self, batch)

    ACTLVTGPolicy.predict_action_chunk = counting
    latencies = []
    try:
        results = evaluate_policy(cfg, [5], latencies=latencies)
    finally:
        ACTLVTGPolicy.predict_action_chunk = original
    assert len(calls) == results[0].steps == len(latencies) and all(ensembled)


def test_teleop_without_its_robot_names_the_id(tmp_path):
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.teleoperators.utils import make_teleoperator_from_config

    from lerobot_lvtg.sim.config_lvtg_sim_scripted import LVTGSimScriptedConfig

    teleop = make_teleoperator_from_config(LVTGSimScriptedConfig(id="lonely", calibration_dir=tmp_path))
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

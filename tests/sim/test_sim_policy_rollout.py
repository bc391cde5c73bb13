"""A trained `act_lvtg` policy driving the `lvtg_sim` robot through stock `lerobot-rollout`, as users type it.

Stock LeRobot 0.6.1's `lerobot-record` no longer runs policies (`RecordConfig.__post_init__` requires a
teleop and `--policy.path` is an unknown argument); its policy-driven counterpart is
`lerobot-rollout --strategy.type=episodic` ("mirrors the behavior of lerobot-record", the docstring of
`lerobot.rollout.strategies.episodic`). Both runs are checked against independent expectations: LeRobot's own
`predict_action` with the checkpoint's pipelines on the recorded frames, and `LVTGSimEnv` replayed
in-process for the same seeds.

`lerobot-rollout --strategy.type=base` records nothing; the robot logs each finished sim episode, checked
against a closed-loop replay. One tiny checkpoint (1 training step, `tactile_mode=raw`, so the tactile
branch and the `lvtg_tactile_enhance` step restored from the checkpoint run) is shared by both runs.
"""

import json
import logging
import os
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.common.control_utils import predict_action
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies import get_policy_class, make_pre_post_processors
from lerobot.robots.utils import make_robot_from_config
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT
from lerobot_lvtg.scripts.lvtg_sim_generate import GenerateDatasetConfig, SimGenerateConfig, generate
from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig
from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig
from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.lvtg_sim_robot import ACTION_KEYS
from lerobot_lvtg.tactile.processor_tactile import TactileEnhanceStep

TASK = "fragile_grasp"
IMAGE_SIZE = 32
# One policy call per 10 steps; short sim episodes that end where a chunk does (see the base-strategy test).
CHUNK = 10
EPISODE_LENGTH = CHUNK
CAMERAS = ("front", TACTILE_LEFT, TACTILE_RIGHT)
BIN = Path(sys.executable).parent
ROBOT_ARGS = ["--robot.type=lvtg_sim", f"--robot.task={TASK}", f"--robot.image_size={IMAGE_SIZE}"]
# The sim runs at 25 Hz (`--fps` defaults to 30); no sounds; no 3 s glide back to the start pose, which
# would step the sim (`RolloutStrategy._teardown_hardware`).
RUNTIME_ARGS = ["--fps=25", "--play_sounds=false", "--return_to_initial_position=false"]


@contextmanager
def _one_thread():
    """One torch thread, as the subprocesses get (`OMP_NUM_THREADS=1`): on a 2-core machine shared with other
    jobs, two OpenMP threads make one policy chunk take up to 2 s instead of 0.06 s."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _run(cmd: list[str], tmp: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(tmp / "hf"), "WANDB_MODE": "disabled"}
    env["OMP_NUM_THREADS"] = "1"  # see `_one_thread`
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp, timeout=300)
    assert out.returncode == 0, f"{cmd[0]} failed:\n{out.stderr[-4000:]}"
    return out


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """`lerobot-train --policy.type=act_lvtg --policy.tactile_mode=raw` on one expert episode of the sim."""
    tmp = tmp_path_factory.mktemp("sim_policy")
    root = tmp / "demos"
    generate(
        SimGenerateConfig(
            env=LVTGSimEnvConfig(task=TASK, image_size=IMAGE_SIZE),
            dataset=GenerateDatasetConfig(
                repo_id="local/sim_demos", root=str(root), num_episodes=1, video=False
            ),
            num_workers=1,
            seed=70,
        )
    )
    _run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=act_lvtg",
            "--policy.tactile_mode=raw",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--policy.pretrained_backbone_weights=null",
            "--policy.n_encoder_layers=1",
            "--policy.n_decoder_layers=1",
            "--policy.n_vae_encoder_layers=1",
            "--policy.dim_model=32",
            "--policy.n_heads=2",
            "--policy.dim_feedforward=64",
            "--policy.latent_dim=8",
            f"--policy.chunk_size={CHUNK}",
            f"--policy.n_action_steps={CHUNK}",
            "--dataset.repo_id=local/sim_demos",
            f"--dataset.root={root}",
            "--num_workers=0",
            "--batch_size=2",
            "--steps=1",
            "--save_freq=1",
            "--wandb.enable=false",
            f"--output_dir={tmp / 'train'}",
        ],
        tmp,
    )
    return tmp / "train" / "checkpoints" / "last" / "pretrained_model"


@pytest.fixture(scope="module")
def policy(checkpoint):
    """The checkpoint loaded in this process the way `lerobot-rollout` loads it (`lerobot.rollout.context`'s
    `_load_pretrained_policy` and `build_rollout_context`): LeRobot's factory and the pipelines saved next to
    the weights."""
    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    cfg.pretrained_path = checkpoint
    model = get_policy_class(cfg.type).from_pretrained(checkpoint, config=cfg).eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(checkpoint))
    assert any(isinstance(step, TactileEnhanceStep) for step in pre.steps)  # restored from the checkpoint

    def act(frame: dict) -> np.ndarray:
        with _one_thread():
            out = predict_action(
                frame, model, torch.device("cpu"), pre, post, use_amp=False, task="", robot_type="lvtg_sim"
            )
        return out.squeeze(0).numpy()

    def reset() -> None:
        model.reset()
        pre.reset()
        post.reset()

    return act, reset


def _frame(obs: dict) -> dict:
    """A sim observation as the policy frame LeRobot builds from the robot's (`build_dataset_frame`)."""
    frame = {OBS_STATE: np.asarray(obs["agent_pos"], np.float32)}
    frame.update({f"{OBS_IMAGES}.{cam}": obs["pixels"][cam] for cam in CAMERAS})
    return frame


def _dataset_frame(item: dict) -> dict:
    """A recorded dataset item back as the uint8 HWC frame the policy saw (the images are lossless PNG)."""
    frame = {OBS_STATE: item[OBS_STATE].numpy()}
    for cam in CAMERAS:
        chw = item[f"{OBS_IMAGES}.{cam}"].numpy()
        frame[f"{OBS_IMAGES}.{cam}"] = (chw.transpose(1, 2, 0) * 255).round().astype(np.uint8)
    return frame


def test_rollout_episodic_records_the_policys_actions_on_the_sims_frames(checkpoint, policy, tmp_path):
    root = tmp_path / "rollout"
    seed = 5
    _run(
        [
            str(BIN / "lerobot-rollout"),
            "--strategy.type=episodic",
            f"--policy.path={checkpoint}",
            *ROBOT_ARGS,
            "--robot.id=eval",
            f"--robot.seed={seed}",
            *RUNTIME_ARGS,
            "--dataset.repo_id=local/rollout_sim_eval",
            f"--dataset.root={root}",
            "--dataset.single_task=grasp",
            "--dataset.fps=25",
            "--dataset.num_episodes=1",
            "--dataset.episode_time_s=3",
            "--dataset.video=false",
            "--dataset.push_to_hub=false",
        ],
        tmp_path,
    )
    ds = LeRobotDataset("local/rollout_sim_eval", root=root)
    assert ds.meta.total_episodes == 1 and ds.meta.robot_type == "lvtg_sim" and ds.meta.fps == 25
    assert ds.meta.features[OBS_STATE]["names"] == ACTION_KEYS == ds.meta.features[ACTION]["names"]
    for cam in CAMERAS:  # tactile frames stored losslessly, as the policy saw them
        assert ds.meta.features[f"{OBS_IMAGES}.{cam}"]["dtype"] == "image"
    assert ds.meta.total_frames >= 2  # real-time paced (75 frames when idle), minus the policy's CPU time
    items = [ds[i] for i in range(min(ds.meta.total_frames, 3 * CHUNK))]  # three policy chunks are plenty
    recorded = np.stack([item[ACTION].numpy() for item in items])

    # The recorded observations are the sim's for that seed, driven by the recorded actions (an untrained
    # policy may end a sim episode early, by damage; the robot then continues with the next seed).
    env = LVTGSimEnv(TASK, image_size=IMAGE_SIZE)
    obs, _ = env.reset(seed=seed)
    try:
        for i, item in enumerate(items):
            frame = _dataset_frame(item)
            np.testing.assert_allclose(frame[OBS_STATE], obs["agent_pos"], atol=1e-6, err_msg=f"frame {i}")
            for cam in CAMERAS:
                np.testing.assert_array_equal(frame[f"{OBS_IMAGES}.{cam}"], obs["pixels"][cam], err_msg=cam)
            obs, _, terminated, truncated, _ = env.step(recorded[i])
            if terminated or truncated:
                seed += 1
                obs, _ = env.reset(seed=seed)
    finally:
        env.close()

    # The recorded actions are the policy's: LeRobot's own inference on the recorded frames, after a reset.
    act, reset = policy
    reset()
    expected = np.stack([act(_dataset_frame(item)) for item in items])
    np.testing.assert_allclose(recorded, expected, atol=1e-6)
    assert np.abs(recorded).max() > 1e-3  # not an idle (zero) command


def test_rollout_base_runs_sim_episodes_the_policy_drives(checkpoint, policy, tmp_path):
    seed = 11
    out = _run(
        [
            str(BIN / "lerobot-rollout"),
            "--strategy.type=base",
            f"--policy.path={checkpoint}",
            "--policy.device=cpu",
            *ROBOT_ARGS,
            "--robot.id=base",
            f"--robot.seed={seed}",
            f"--robot.episode_length={EPISODE_LENGTH}",
            *RUNTIME_ARGS,
            "--duration=4",
        ],
        tmp_path,
    )
    # The base strategy records nothing; the robot logs each finished episode.
    marker = "lvtg_sim episode ended: "
    logged = [json.loads(line.split(marker, 1)[1]) for line in out.stderr.splitlines() if marker in line]
    assert logged, out.stderr[-3000:]
    assert [e["seed"] for e in logged] == list(range(seed, seed + len(logged)))

    # Replayed in-process as the base strategy runs it: the policy reset once
    # (`RolloutStrategy._init_engine`), then in closed loop on `LVTGSimEnv` across episodes, the next seed
    # starting as one ends.
    # Episodes end where a chunk does, so this also checks that the robot starts the next episode at once:
    # each chunk after the first is computed on a new episode's first frame, not on the last frame of the
    # previous episode.
    act, reset = policy
    reset()
    env = LVTGSimEnv(TASK, image_size=IMAGE_SIZE, episode_length=EPISODE_LENGTH)
    obs, _ = env.reset(seed=seed)
    try:
        for episode in logged[:3]:
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(act(_frame(obs)))
                done = terminated or truncated
            for key in ("step", "is_success", "slip_count", "damage_count", "failure"):
                assert episode[key] == info[key], (episode["seed"], key)
            np.testing.assert_allclose(episode["state"], obs["agent_pos"], atol=1e-5, err_msg=str(episode))
            obs, _ = env.reset(seed=episode["seed"] + 1)
    finally:
        env.close()


def test_robot_logs_an_ended_episode_and_starts_the_next_at_once(tmp_path, caplog):
    """No teleop resets the sim under a policy: the robot does, before the next observation is read."""
    cfg = LVTGSimRobotConfig(
        id="reset", task="wipe", image_size=16, seed=20, episode_length=3, calibration_dir=tmp_path
    )
    with pytest.raises(ValueError, match="`episode_length` must be positive"):
        LVTGSimRobotConfig(episode_length=0)
    robot = make_robot_from_config(cfg)
    env = LVTGSimEnv("wipe", image_size=16, episode_length=3)
    caplog.set_level(logging.INFO, logger="lerobot_lvtg.sim.lvtg_sim_robot")
    robot.connect()
    try:
        obs, _ = env.reset(seed=20)
        for _ in range(3):
            action = robot.get_observation()  # hold the current position
            robot.send_action(action)
            obs, _, _, truncated, info = env.step(np.array([action[k] for k in ACTION_KEYS], np.float32))
        assert truncated
        marker = "lvtg_sim episode ended: "
        logged = [
            json.loads(r.getMessage().split(marker, 1)[1]) for r in caplog.records if marker in r.getMessage()
        ]
        assert len(logged) == 1 and logged[0]["seed"] == 20 and logged[0]["step"] == info["step"] == 3
        np.testing.assert_allclose(logged[0]["state"], obs["agent_pos"], atol=1e-6)
        # The very next observation is the next seed's first frame.
        first, _ = env.reset(seed=21)
        nxt = robot.get_observation()
        np.testing.assert_allclose([nxt[k] for k in ACTION_KEYS], first["agent_pos"], atol=1e-6)
        np.testing.assert_array_equal(nxt["front"], first["pixels"]["front"])
        np.testing.assert_array_equal(nxt[TACTILE_LEFT], first["pixels"][TACTILE_LEFT])
    finally:
        robot.disconnect()
        env.close()


class _PredictActionPolicy:
    """The `policy` fixture (LeRobot's `predict_action`) in the shape `run_policy_episode` drives."""

    def __init__(self, policy):
        self._act, self._reset = policy

    def reset(self):
        self._reset()

    def act(self, obs, task_description):
        return self._act(_frame(obs))


def test_sim_dagger_appends_the_policys_episodes_labelled_by_the_expert(checkpoint, policy, tmp_path):
    """`lvtg-sim-dagger`: the base demos come through unchanged, followed by one episode per seed in which
    the policy drove and the actions are the expert's labels, equal to the same episodes run here with
    LeRobot's own inference."""
    from lerobot_lvtg.sim.policy_rollout import run_policy_episode

    base = checkpoint.parents[3] / "demos"
    root = tmp_path / "dagger"
    length, seed = 40, 3_000_000
    _run(
        [
            str(BIN / "lvtg-sim-dagger"),
            f"--policy.path={checkpoint}",
            "--policy.device=cpu",
            f"--env.task={TASK}",
            f"--env.image_size={IMAGE_SIZE}",
            f"--env.episode_length={length}",
            "--dataset.repo_id=local/sim_dagger",
            f"--dataset.root={root}",
            "--dataset.num_episodes=2",
            "--dataset.video=false",
            f"--base_dataset.root={base}",
        ],
        tmp_path,
    )
    out, demos = LeRobotDataset("local/sim_dagger", root=root), LeRobotDataset("local/sim_demos", root=base)
    assert out.meta.total_episodes == demos.meta.total_episodes + 2 == 3
    for i in range(demos.meta.total_frames):
        for key in (OBS_STATE, ACTION, f"{OBS_IMAGES}.{TACTILE_LEFT}"):
            torch.testing.assert_close(out[i][key], demos[i][key])
    episodes = [
        json.loads(line) for line in (root / "meta" / "lvtg_sim_episodes.jsonl").read_text().splitlines()
    ]
    assert [e["episode_index"] for e in episodes] == [0, 1, 2]
    assert [e["seed"] for e in episodes[1:]] == [seed, seed + 1]
    assert {e["controller"] for e in episodes[1:]} == {"policy, expert labels"}
    assert (root / "meta" / "lvtg_calibration").is_dir()

    env = LVTGSimEnv(TASK, image_size=IMAGE_SIZE, episode_length=length)
    try:
        for k, s in enumerate((seed, seed + 1)):
            result, frames = run_policy_episode(env, _PredictActionPolicy(policy), s, expert_labels=True)
            start = out.meta.episodes["dataset_from_index"][1 + k]
            items = [out[start + t] for t in range(result.steps)]
            assert out.meta.episodes["length"][1 + k] == result.steps == episodes[1 + k]["steps"]
            np.testing.assert_allclose(
                np.stack([it[ACTION].numpy() for it in items]), frames[ACTION], atol=1e-5
            )
            np.testing.assert_allclose(
                np.stack([it[OBS_STATE].numpy() for it in items]), frames["agent_pos"], atol=1e-5
            )
    finally:
        env.close()


def test_sim_dagger_refuses_a_base_dataset_with_other_features(checkpoint, tmp_path):
    from lerobot_lvtg.scripts.lvtg_sim_dagger import BaseDatasetConfig, SimDaggerConfig, dagger
    from lerobot_lvtg.utils.errors import UsageError

    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    cfg.pretrained_path = checkpoint
    config = SimDaggerConfig(
        env=LVTGSimEnvConfig(task=TASK, image_size=2 * IMAGE_SIZE),
        policy=cfg,
        dataset=GenerateDatasetConfig(repo_id="local/x", root=str(tmp_path / "out"), video=False),
        base_dataset=BaseDatasetConfig(root=str(checkpoint.parents[3] / "demos")),
    )
    with pytest.raises(UsageError, match=r"observation\.images\.front"):
        dagger(config)
    assert not (tmp_path / "out").exists()
    # Same shapes, other tactile frames: a copy of the base whose calibration index says "enhanced".
    import shutil

    base = tmp_path / "enhanced_base"
    shutil.copytree(checkpoint.parents[3] / "demos", base)
    index_path = base / "meta" / "lvtg_calibration" / "index.json"
    index = json.loads(index_path.read_text())
    index["cameras"]["tactile_left"]["representation"] = "enhanced"
    index_path.write_text(json.dumps(index))
    config.env = LVTGSimEnvConfig(task=TASK, image_size=IMAGE_SIZE)
    config.base_dataset = BaseDatasetConfig(root=str(base))
    with pytest.raises(UsageError, match=r"'tactile_left' as 'enhanced' frames.*--env.tactile=enhanced"):
        dagger(config)
    assert not (tmp_path / "out").exists()

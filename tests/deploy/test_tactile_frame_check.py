"""`lvtg_tactile_frame_check`: a robot's tactile frames are checked against the checkpoint before it moves.

The step itself, the checkpoints that carry it, and `lerobot-rollout`'s own context + base strategy with the
`lvtg_sim` robot (its deployment path), which must fail before the first action on a mismatch.
"""

import json
import threading

import numpy as np
import pytest
import torch
from deploy_helpers import IMAGE_SIZE, save_checkpoint
from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot.policies import make_pre_post_processors
from lerobot.utils.constants import OBS_IMAGES

from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig, sim_tactile_cameras
from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.fingers import sim_finger_calibration
from lerobot_lvtg.tactile.enhance import enhance
from lerobot_lvtg.tactile.frame_check import TactileFrameCheckStep, TactileFrameMismatchError, frame_kind

LEFT = f"{OBS_IMAGES}.tactile_left"


@pytest.fixture(scope="module")
def sim_frames():
    """One sim finger's raw (96x128), rectified (48x64) and enhanced frames, float (1, 3, H, W)."""
    frames = {}
    for tactile in ("raw", "rectified"):
        env = LVTGSimEnv("fragile_grasp", image_size=IMAGE_SIZE, tactile=tactile)
        obs, _ = env.reset(seed=2)
        env.close()
        frames[tactile] = obs["pixels"]["tactile_left"]
    cal = sim_finger_calibration("left")
    frames["enhanced"] = enhance(frames["rectified"], cal.reference, cal.alpha, cal.gain)
    return {
        k: torch.from_numpy(np.ascontiguousarray(v)).permute(2, 0, 1)[None].float() / 255
        for k, v in frames.items()
    }


def _step(representation="rectified", shape=(3, 48, 64)):
    cal = sim_finger_calibration("left")
    sizes = {LEFT: {"image_size": list(cal.image_size), "roi_size": list(cal.roi_size)}}
    feature = PolicyFeature(type=FeatureType.VISUAL, shape=shape)
    return TactileFrameCheckStep.for_features({LEFT: feature}, {LEFT: representation}, sizes)


def test_frame_kind_tells_enhanced_frames_from_camera_frames(sim_frames):
    assert frame_kind(sim_frames["enhanced"]) == "enhanced"
    assert frame_kind(sim_frames["rectified"]) == "not_enhanced"
    assert frame_kind(sim_frames["raw"]) == "not_enhanced"
    assert frame_kind(torch.zeros(1, 3, 48, 64)) is None  # a black frame is not judged


def test_raw_frames_for_a_rectified_policy_name_the_camera_and_both_shapes(sim_frames):
    step = _step()
    with pytest.raises(TactileFrameMismatchError) as e:
        step.observation({LEFT: sim_frames["raw"]})
    message = str(e.value)
    assert isinstance(e.value, ValueError)
    for part in (
        "'tactile_left'",
        LEFT,
        "raw frames of shape (96, 128, 3)",
        "rectified frames of shape (48, 64, 3)",
    ):
        assert part in message, message
    with pytest.raises(TactileFrameMismatchError, match=r"\(96, 128, 3\)"):
        step.check_shapes({LEFT: (96, 128, 3)})  # the same refusal from a robot's declared features
    with pytest.raises(TactileFrameMismatchError, match="has no such camera"):
        step.check_shapes({f"{OBS_IMAGES}.front": (32, 32, 3)})


def test_matching_frames_pass_and_the_representation_is_checked_once(sim_frames):
    step = _step()
    observation = {LEFT: sim_frames["rectified"]}
    assert step.observation(dict(observation))[LEFT] is sim_frames["rectified"]  # untouched
    step.check_shapes({LEFT: (48, 64, 3)})
    step.observation({LEFT: sim_frames["enhanced"]})  # representation judged on the first frame only
    step.reset()
    with pytest.raises(TactileFrameMismatchError, match="enhanced frames of shape .* rectified frames"):
        step.observation({LEFT: sim_frames["enhanced"]})
    enhanced_policy = _step("enhanced")
    enhanced_policy.observation({LEFT: sim_frames["enhanced"]})
    with pytest.raises(
        TactileFrameMismatchError, match="gives rectified frames .* trained on enhanced frames"
    ):
        _step("enhanced").observation({LEFT: sim_frames["rectified"]})
    raw_policy = _step("raw", shape=(3, 96, 128))
    raw_policy.observation({LEFT: sim_frames["raw"]})
    with pytest.raises(
        TactileFrameMismatchError, match=r"rectified frames of shape \(48, 64, 3\).* raw frames"
    ):
        _step("raw", shape=(3, 96, 128)).observation({LEFT: sim_frames["rectified"]})


def test_checkpoints_carry_the_check_through_lerobots_loader(tmp_path, sim_frames):
    checkpoint = save_checkpoint(tmp_path / "ckpt", "raw")
    saved = json.loads((checkpoint / "policy_preprocessor.json").read_text())["steps"]
    names = [s["registry_name"] for s in saved]
    assert names.index("lvtg_tactile_frame_check") < names.index("device_processor")
    entry = saved[names.index("lvtg_tactile_frame_check")]["config"]["frames"][LEFT]
    assert entry == {
        "shape": [3, 48, 64],
        "representation": "rectified",
        "image_size": [128, 96],
        "roi_size": [64, 48],
    }
    config = PreTrainedConfig.from_pretrained(checkpoint)
    pre, _ = make_pre_post_processors(config, pretrained_path=str(checkpoint))
    (loaded,) = [step for step in pre.steps if isinstance(step, TactileFrameCheckStep)]
    assert loaded.frames[LEFT] == entry
    front = torch.rand(1, 3, IMAGE_SIZE, IMAGE_SIZE)
    observation = {f"{OBS_IMAGES}.front": front, "observation.state": torch.zeros(1, 4)}
    with pytest.raises(TactileFrameMismatchError, match=r"\(96, 128, 3\).*\(48, 64, 3\)"):
        pre({**observation, LEFT: sim_frames["raw"], f"{OBS_IMAGES}.tactile_right": sim_frames["raw"]})
    none = save_checkpoint(tmp_path / "none", "none")
    steps = json.loads((none / "policy_preprocessor.json").read_text())["steps"]
    assert "lvtg_tactile_frame_check" not in [s["registry_name"] for s in steps]  # touch unused


def _rollout(checkpoint, tmp_path, name, cameras, monkeypatch, sent, duration_s=0.0):
    """LeRobot's `lerobot-rollout` sequence (context, base strategy setup / run / teardown); the actions the
    robot receives are appended to `sent`."""
    from lerobot.rollout import RolloutConfig, build_rollout_context, create_strategy
    from lerobot.rollout.configs import BaseStrategyConfig

    from lerobot_lvtg.sim.lvtg_sim_robot import LVTGSimRobot

    original = LVTGSimRobot.send_action
    monkeypatch.setattr(LVTGSimRobot, "send_action", lambda self, a: sent.append(a) or original(self, a))
    policy = PreTrainedConfig.from_pretrained(checkpoint)
    policy.pretrained_path = checkpoint
    robot = LVTGSimRobotConfig(
        id=name, image_size=IMAGE_SIZE, calibration_dir=tmp_path / "calib", cameras=cameras
    )
    cfg = RolloutConfig(
        robot=robot,
        policy=policy,
        strategy=BaseStrategyConfig(),
        fps=25,
        duration=duration_s,
        device="cpu",
        task="grasp",
        play_sounds=False,
        return_to_initial_position=False,
    )
    shutdown = threading.Event()
    ctx = build_rollout_context(cfg, shutdown)
    strategy = create_strategy(cfg.strategy)
    try:
        strategy.setup(ctx)
        strategy.run(ctx)
    finally:
        strategy.teardown(ctx)


def test_rollout_refuses_raw_fingers_for_a_rectified_policy_before_the_first_action(tmp_path, monkeypatch):
    checkpoint = save_checkpoint(tmp_path / "ckpt", "raw")
    sent = []
    with pytest.raises(TactileFrameMismatchError) as e:
        _rollout(checkpoint, tmp_path, "rollout_raw", sim_tactile_cameras("raw"), monkeypatch, sent)
    assert sent == []
    assert "raw frames of shape (96, 128, 3)" in str(e.value)
    assert "rectified frames of shape (48, 64, 3)" in str(e.value)
    # The matching fingers run: actions reach the robot.
    _rollout(checkpoint, tmp_path, "rollout_ok", sim_tactile_cameras("rectified"), monkeypatch, sent, 0.4)
    assert len(sent) >= 1

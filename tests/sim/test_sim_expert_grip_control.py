"""The grasping experts' force-servo grip law (`FragileGraspExpert.grip_control="servo"`)."""

import numpy as np
import pytest
from sim_helpers import ReplayPolicy, first_lift_step

from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.experts import DESCEND_STEPS, REACH_STEPS, FragileGraspExpert, make_expert
from lerobot_lvtg.sim.policy_rollout import run_policy_episode
from lerobot_lvtg.sim.rollout import make_controller, run_episode


def _servo_episode(env, seed):
    """The servo expert's episode: per step the weaker pad's sensed force and the contact forces
    (`physics.touch()`), both read before the command, and the command; its f*."""
    env.reset(seed=seed)
    expert = make_controller(env, "expert", seed, grip_control="servo")
    expert.reset()
    forces, touches, commands = [], [], []
    while True:
        forces.append(float(env.sim_task.physics.pad_normal_forces().min()))
        touches.append(env.sim_task.physics.touch())
        commands.append(expert.act())
        _, _, terminated, truncated, info = env.step(commands[-1])
        if terminated or truncated:
            return np.array(forces), touches, np.stack(commands), expert.f_target, info


@pytest.mark.parametrize("seed", [0, 2, 7])
def test_servo_expert_holds_its_force_target_while_lifted(seed):
    """A proportional controller on an integrating plant settles at its set point: over the last 10 steps
    of the lift, the weaker pad's force is within 0.05 N of f*, and the grasp succeeds."""
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        forces, _, commands, f_target, info = _servo_episode(env, seed)
        stiffness = env.sim_task.params["stiffness"]
    finally:
        env.close()
    assert info["is_success"], (seed, stiffness)
    lifted = commands[:, 2] > commands[REACH_STEPS + DESCEND_STEPS, 2] + 1e-6
    assert lifted.sum() >= 20
    np.testing.assert_allclose(forces[lifted][-10:], f_target, atol=0.05)


def test_servo_expert_opens_a_grip_that_squeezes_too_hard():
    """Labelling a policy that squeezes 0.5 mm past the servo expert's grip once lifted: wherever the weaker
    pad presses harder than f* (by more than 0.05 N), the label opens the jaws from the executed command by
    exactly the law's step; the threshold script instead labels back the grip it lifted at."""
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        forces, _, commands, f_target, _ = _servo_episode(env, 3)
        lift = first_lift_step(commands)
        squeezing = commands.copy()
        squeezing[lift:, 3] -= 0.0005
        trace = []
        _, labelled = run_policy_episode(
            env, ReplayPolicy(squeezing), 3, trace, expert_labels=True, grip_control="servo"
        )
        _, threshold_labels = run_policy_episode(env, ReplayPolicy(squeezing), 3, expert_labels=True)
    finally:
        env.close()
    executed = np.array([r["action"] for r in trace])
    # The weaker pad's force each label was made from: read after the previous step.
    felt = np.array([min(r["pad_normal"]) for r in trace])[:-1]
    labels = labelled["action"][1:, 3]
    over = np.flatnonzero(felt > f_target + 0.05)
    over = over[over >= lift]
    assert len(over) >= 5
    expected = executed[over, 3] + np.minimum(
        FragileGraspExpert.SERVO_GAIN * (felt[over] - f_target), FragileGraspExpert.SERVO_MAX_OPEN
    )
    np.testing.assert_allclose(labels[over], expected, atol=1e-7)
    assert np.all(labels[over] > executed[over, 3])
    # The threshold script's labels after its lift decision are one constant grip, the one it lifted at.
    threshold_lifted = threshold_labels["action"][-10:, 3]
    np.testing.assert_allclose(threshold_lifted, threshold_lifted[0], atol=1e-7)


def test_threshold_is_the_default_grip_law():
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        default, frames = run_episode(env, "expert", 1, record=True)
        threshold, threshold_frames = run_episode(env, "expert", 1, record=True, grip_control="threshold")
    finally:
        env.close()
    np.testing.assert_array_equal(frames["action"], threshold_frames["action"])
    assert default == threshold


@pytest.mark.parametrize(
    ("task", "law", "named"), [("wipe", "servo", "'wipe'"), ("fragile_grasp", "bang_bang", "'bang_bang'")]
)
def test_grip_control_is_refused_where_it_does_not_apply(task, law, named):
    env = LVTGSimEnv(task, obs_type="agent_pos")
    try:
        with pytest.raises(ValueError, match=f"expert_grip_control.*{named}"):
            make_expert(env.sim_task, grip_control=law)
    finally:
        env.close()


def test_generated_demos_are_the_servo_experts_episodes(tmp_path):
    """`lvtg-sim-generate --expert_grip_control=servo` records the servo expert's commands and states, and
    says so in `meta/lvtg_sim_episodes.jsonl`."""
    import json

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import ACTION, OBS_STATE

    from lerobot_lvtg.scripts.lvtg_sim_generate import SimGenerateConfig, generate
    from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig

    cfg = SimGenerateConfig(
        env=LVTGSimEnvConfig(task="fragile_grasp", image_size=32), seed=2, num_workers=1,
        expert_grip_control="servo",
    )  # fmt: skip
    cfg.dataset.root, cfg.dataset.repo_id, cfg.dataset.num_episodes = str(tmp_path / "ds"), "local/servo", 1
    root = generate(cfg)
    (made,) = [
        json.loads(line) for line in (root / "meta" / "lvtg_sim_episodes.jsonl").read_text().splitlines()
    ]
    assert made["expert_grip_control"] == "servo"
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        _, servo = run_episode(env, "expert", 2, record=True, grip_control="servo")
        _, threshold = run_episode(env, "expert", 2, record=True)
    finally:
        env.close()
    stored = LeRobotDataset("local/servo", root=root).hf_dataset.with_format("numpy")
    np.testing.assert_allclose(np.stack(stored[ACTION]), servo["action"], atol=1e-6)
    np.testing.assert_allclose(np.stack(stored[OBS_STATE]), servo["agent_pos"], atol=1e-6)
    assert servo["action"].shape != threshold["action"].shape or not np.allclose(
        servo["action"], threshold["action"]
    )


def test_commands_refuse_a_grip_law_where_it_does_not_apply():
    from lerobot_lvtg.scripts.lvtg_sim_eval import SimEvalConfig
    from lerobot_lvtg.scripts.lvtg_sim_generate import SimGenerateConfig
    from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig

    with pytest.raises(ValueError, match="expert_grip_control.*controller=expert"):
        SimGenerateConfig(controller="blind", expert_grip_control="servo")
    with pytest.raises(ValueError, match="expert_grip_control.*'wipe'"):
        SimGenerateConfig(env=LVTGSimEnvConfig(task="wipe"), expert_grip_control="servo")
    with pytest.raises(ValueError, match="expert_grip_control.*controller=expert"):
        SimEvalConfig(controller="blind", expert_grip_control="servo")
    with pytest.raises(ValueError, match="expert_grip_control.*'pinch'"):
        SimEvalConfig(expert_grip_control="pinch")


@pytest.mark.parametrize("seed", [0, 5])
def test_pour_servo_tightens_with_the_shear_and_never_past_the_cap(seed):
    """Lifted, each grip change is the servo's step on the force the load asks for: every pad at least
    shear / 0.4 N (and f*), no pad above the 3.4 N cap, computed here from the touch it read. The load
    does grow (the grip closes while it pours), and the cup is held."""
    env = LVTGSimEnv("pour", obs_type="agent_pos")
    try:
        _, touches, commands, f_target, info = _servo_episode(env, seed)
    finally:
        env.close()
    assert info["is_success"], seed
    lift = first_lift_step(commands)
    for t in range(lift, len(commands)):
        normal, shear = touches[t].normal, touches[t].shear
        wanted = max(float(np.max(shear / 0.4 - normal)), f_target - float(normal.min()))
        error = min(wanted, 3.4 - float(normal.max()))
        step = np.clip(FragileGraspExpert.SERVO_GAIN * error, -0.00015, 0.0003)
        assert commands[t, 3] == pytest.approx(commands[t - 1, 3] - step, abs=2e-7), t
    assert commands[-1, 3] < commands[lift, 3] - 0.0005  # tightened by more than half a millimetre


def test_pour_servo_opens_a_grip_that_squeezes_past_the_cap():
    """A policy that squeezes 2 mm past the servo's grip once lifted presses a pad above the 3.4 N cap;
    there the servo's label opens from the executed command, while the threshold script's labels never
    open the executed grip (it only tightens)."""
    env = LVTGSimEnv("pour", obs_type="agent_pos")
    try:
        _, _, commands, _, _ = _servo_episode(env, 0)
        lift = first_lift_step(commands)
        squeezing = commands.copy()
        squeezing[lift:, 3] -= 0.002
        trace = []
        _, servo_labels = run_policy_episode(
            env, ReplayPolicy(squeezing), 0, trace, expert_labels=True, grip_control="servo"
        )
        threshold_trace = []
        _, threshold_labels = run_policy_episode(
            env, ReplayPolicy(squeezing), 0, threshold_trace, expert_labels=True
        )
    finally:
        env.close()
    executed = np.array([r["action"] for r in trace])
    felt = np.array([max(r["pad_normal"]) for r in trace])[:-1]  # the force each label was made from
    over = np.flatnonzero(felt > 3.4 + 0.05)
    over = over[over >= lift]
    assert len(over) >= 5
    assert np.all(servo_labels["action"][1:, 3][over] > executed[over, 3])
    executed_threshold = np.array([r["action"] for r in threshold_trace])
    labels = threshold_labels["action"][1:, 3]
    assert np.all(labels[lift:] <= executed_threshold[lift:-1, 3] + 1e-7)

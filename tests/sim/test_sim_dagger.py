"""The expert labelling states another controller visits (`Controller.take_over`, `run_policy_episode`)."""

import numpy as np
import pytest
from sim_helpers import ReplayPolicy, first_lift_step

from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.experts import DESCEND_STEPS, FAST_CLOSE, REACH_STEPS, SLOW_ZONE
from lerobot_lvtg.sim.policy_rollout import run_policy_episode
from lerobot_lvtg.sim.rollout import make_controller, run_episode
from lerobot_lvtg.sim.tasks import OPEN


@pytest.mark.parametrize("task", ["fragile_grasp", "wipe", "pour"])
def test_expert_taking_over_its_own_commands_is_the_plain_expert(task):
    """Adopting exactly what it commanded changes nothing: the same commands and outcome as `run_episode`
    (up to the float32 rounding of a command, which the script otherwise keeps in float64)."""
    env = LVTGSimEnv(task, obs_type="agent_pos")
    try:
        seed = 4
        expected, frames = run_episode(env, "expert", seed, record=True)
        env.reset(seed=seed)
        expert = make_controller(env, "expert", seed)
        expert.reset()
        commands = []
        while True:
            command = expert.act()
            commands.append(command)
            _, _, terminated, truncated, info = env.step(command)
            expert.take_over(command)
            if terminated or truncated:
                break
        np.testing.assert_allclose(np.stack(commands), frames["action"], atol=1e-6)
        assert info["is_success"] == expected.success and info["step"] == expected.steps
    finally:
        env.close()


def test_full_expert_mix_reproduces_the_experts_episode():
    """With every step executing the expert's label, the labelled episode is the expert's own demo."""
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        expected, frames = run_episode(env, "expert", 9, record=True)
        result, labelled = run_policy_episode(
            env, ReplayPolicy(np.zeros((1, 4))), 9, expert_labels=True, expert_mix=1.0
        )
    finally:
        env.close()
    np.testing.assert_allclose(labelled["action"], frames["action"], atol=1e-6)
    np.testing.assert_allclose(labelled["agent_pos"], frames["agent_pos"], atol=1e-6)
    assert (result.success, result.steps, result.damage_count) == (
        expected.success,
        expected.steps,
        expected.damage_count,
    )


def test_labels_continue_from_the_policys_grip():
    """A policy that descends like the expert but never closes: from the first closing step on, each label
    closes the jaws one fast step from where the policy holds them (fully open), never from the expert's
    own, further closed, opening (a narrow box: 28.7 mm). Expected values from the script's constants."""
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        _, frames = run_episode(env, "expert", 0, record=True)
        never_closes = frames["action"].copy()
        never_closes[:, 3] = OPEN
        result, labelled = run_policy_episode(env, ReplayPolicy(never_closes), 0, expert_labels=True)
        width = env.sim_task.params["width"]
    finally:
        env.close()
    closing = REACH_STEPS + DESCEND_STEPS
    labels = labelled["action"]
    # Reach and descent are timed: the same labels as the expert's own demo.
    np.testing.assert_array_equal(labels[:closing], frames["action"][:closing])
    # The slow zone starts at most 3 mm (the expert's own face error) plus 3 mm beyond SLOW_ZONE from the face.
    assert width / 2 + 0.006 + SLOW_ZONE < OPEN - FAST_CLOSE
    np.testing.assert_allclose(labels[closing:, 3], OPEN - FAST_CLOSE, atol=1e-7)
    assert not result.success  # the box was never grasped


def test_labels_after_the_lift_decision_restore_the_contact_grip():
    """Once the expert has felt its target force and decided to lift, a grip the policy lets creep open is
    labelled back to the grip at which that force was felt."""
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        _, frames = run_episode(env, "expert", 5, record=True)
        expert_commands = frames["action"]
        # The step at which the expert started lifting, and the grip it held from then on.
        lift = first_lift_step(expert_commands)
        contact_grip = expert_commands[lift, 3]
        creeping = expert_commands.copy()
        creeping[lift:, 3] = contact_grip + 0.00003 * np.arange(1, len(creeping) - lift + 1)
        _, labelled = run_policy_episode(env, ReplayPolicy(creeping), 5, expert_labels=True)
    finally:
        env.close()
    np.testing.assert_allclose(labelled["action"][lift:, 3], contact_grip, atol=1e-7)
    assert np.all(creeping[lift + 1 : len(labelled["action"]), 3] > contact_grip)


def test_expert_mix_is_validated():
    env = LVTGSimEnv("wipe", obs_type="agent_pos")
    try:
        with pytest.raises(ValueError, match="expert_mix"):
            run_policy_episode(env, ReplayPolicy(np.zeros((1, 4))), 0, expert_labels=True, expert_mix=1.5)
    finally:
        env.close()


def test_lift_labels_continue_from_the_executed_height():
    """A policy that stays at the grasp height for 8 steps after the expert decided to lift: each of those
    labels asks for one lift step (1/30 of the 10 cm lift) above where the hand was commanded, the first
    two (the decision step counts as the lift's first), instead of a timed ramp that runs away from it."""
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        _, frames = run_episode(env, "expert", 5, record=True)
        expert_commands = frames["action"]
        lift = first_lift_step(expert_commands)
        grasp_z = float(expert_commands[lift - 1, 2])
        late = expert_commands.copy()
        late[lift : lift + 8, 2] = grasp_z
        _, labelled = run_policy_episode(env, ReplayPolicy(late), 5, expert_labels=True)
    finally:
        env.close()
    step = 0.1 / 30
    expected = grasp_z + step * np.array([2, 1, 1, 1, 1, 1, 1, 1])
    np.testing.assert_allclose(labelled["action"][lift : lift + 8, 2], expected, atol=1e-6)
    # Whatever the policy then does, every later label is one step above its previous command (capped).
    n = len(labelled["action"])
    assert n >= lift + 9
    np.testing.assert_allclose(
        labelled["action"][lift + 1 : n, 2],
        np.minimum(late[lift : n - 1, 2] + step, grasp_z + 0.1),
        atol=1e-6,
    )


def test_pour_labels_while_lifted_tighten_from_the_executed_grip():
    """The pour expert tightens on incipient slip from whatever grip it holds: for a policy that holds
    0.3 mm looser once lifted, every lifted label is the executed grip or one 0.2 mm tightening step
    from it, never the expert's own grip."""
    env = LVTGSimEnv("pour", obs_type="agent_pos")
    try:
        _, frames = run_episode(env, "expert", 2, record=True)
        lift = first_lift_step(frames["action"])
        looser = frames["action"].copy()
        looser[lift:, 3] += 0.0003
        _, labelled = run_policy_episode(env, ReplayPolicy(looser), 2, expert_labels=True)
    finally:
        env.close()
    n = len(labelled["action"])
    steps = labelled["action"][lift + 1 : n, 3] - looser[lift : n - 1, 3]
    assert n > lift + 10
    assert np.all(np.isclose(steps, 0.0, atol=1e-7) | np.isclose(steps, -0.0002, atol=1e-7))

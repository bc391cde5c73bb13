"""The sim tasks: touch matters (expert vs best blind constant), and each event fires when provoked."""

import numpy as np
import pytest

from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.experts import BLIND
from lerobot_lvtg.sim.rollout import run_episode, run_episodes

SEEDS = range(500, 512)  # fixed evaluation seeds for the rate checks


@pytest.mark.parametrize("task", ["fragile_grasp", "wipe", "pour"])
def test_expert_succeeds_and_best_blind_constant_is_far_below(task):
    expert = np.mean([r.success for r in run_episodes(task, "expert", SEEDS)])
    grid = BLIND[task].grid[1::3]  # every third value of the tuning grid (covers its best region)
    blind = max(np.mean([r.success for r in run_episodes(task, "blind", SEEDS, float(v))]) for v in grid)
    assert expert >= 11 / 12
    # The best *fixed* squeeze / depth, chosen with hindsight on these very seeds, still fails often.
    assert blind <= 0.7
    assert expert - blind >= 0.3


def _run(task, controller, params, value=None, seed=0):
    env = LVTGSimEnv(task, obs_type="agent_pos")
    obs, _ = env.reset(seed=seed, options={"params": params})
    from lerobot_lvtg.sim.rollout import make_controller

    ctl = make_controller(env, controller, seed, value)
    ctl.reset()
    infos = []
    while True:
        obs, reward, terminated, truncated, info = env.step(ctl.act())
        infos.append(info)
        if terminated or truncated:
            return env, infos, terminated


FRAGILE = {"x": 0.0, "y": 0.0, "width": 0.036, "stiffness": 1500.0, "f_break": 2.5}


def test_fragile_grasp_break_is_detected():
    # 8 mm past the faces of a stiff finger: k * s = 12 N >> F_break.
    env, infos, terminated = _run("fragile_grasp", "blind", FRAGILE, value=0.008)
    assert terminated and infos[-1]["damage"] and infos[-1]["failure"] == "damage"
    assert infos[-1]["damage_count"] == 1 and not infos[-1]["is_success"]
    assert sum(i["damage"] for i in infos) == 1  # one event, not one per step
    assert env.sim_task.state.broken


def test_fragile_grasp_slip_is_detected():
    # 0.5 mm on a soft finger: 0.125 N per pad, far below the ~0.9 N the 150 g box needs.
    params = {**FRAGILE, "stiffness": 250.0}
    env, infos, terminated = _run("fragile_grasp", "blind", params, value=0.0005)
    assert terminated and infos[-1]["failure"] == "slip" and not infos[-1]["is_success"]
    assert infos[-1]["slip_count"] >= 1 and any(i["slip"] for i in infos)
    assert infos[-1]["damage_count"] == 0


def test_fragile_grasp_success_is_detected():
    env, infos, terminated = _run("fragile_grasp", "expert", FRAGILE)
    assert terminated and infos[-1]["is_success"] and infos[-1]["failure"] == ""
    assert not any(i["is_success"] for i in infos[:-1])
    # Success means lifted >= 6 cm for 20 steps with the box intact.
    assert env.physics.object_pos()[2] - env.sim_task.object_spec.half_size[2] >= 0.06
    assert not env.sim_task.state.broken


WIPE = {"height": 0.008, "tilt": 0.0, "plate_y": 0.0}


def test_wipe_damage_and_force_window_are_detected():
    # Pressing 16 mm below the nominal plate on a plate 8 mm higher: 24 mm x 400 N/m >> 5 N.
    _, infos, terminated = _run("wipe", "blind", WIPE, value=0.016)
    assert terminated and infos[-1]["failure"] == "damage" and infos[-1]["damage_count"] == 1
    # 2 mm on a plate 8 mm *lower*: never touches, so the stroke never starts and nothing is wiped.
    _, infos, _ = _run("wipe", "blind", {**WIPE, "height": -0.008}, value=0.002)
    assert not infos[-1]["is_success"] and infos[-1]["damage_count"] == 0
    _, infos, terminated = _run("wipe", "expert", {**WIPE, "tilt": 0.05})
    assert terminated and infos[-1]["is_success"]


def test_pour_slips_only_once_the_load_arrives():
    params = {"x": 0.0, "y": 0.0, "width": 0.033, "stiffness": 400.0, "full_mass": 0.4, "pour_start": 90.0,
              "com_shift": 0.0, "f_break": 4.0}  # fmt: skip
    # 3 mm x 400 N/m = 1.2 N per pad holds the empty 60 g cup but not the 400 g full one (needs ~2.5 N).
    env, infos, terminated = _run("pour", "blind", params, value=0.003)
    assert terminated and infos[-1]["failure"] == "slip"
    first_slip = next(i["step"] for i in infos if i["slip"])
    assert first_slip > params["pour_start"]
    env, infos, terminated = _run("pour", "expert", params)
    assert terminated and infos[-1]["is_success"] and infos[-1]["damage_count"] == 0


def test_run_episode_records_what_the_env_saw():
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    result, frames = run_episode(env, "expert", seed=3, record=True)
    assert frames["action"].shape == (result.steps, 4) and frames["agent_pos"].shape == (result.steps, 4)
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(frames["agent_pos"][0], obs["agent_pos"])


@pytest.mark.parametrize("centre_by_touch", [True, False])
def test_off_centre_grasp_is_saved_only_by_touch_centring(centre_by_touch):
    """A 3 mm error in the expert's object y: the nearer pad pushes the box along the table and the pushing
    adds to the squeeze. Re-centring by touch ends with the hand over the box (within 1 mm, read from the
    physics) and the box lifted intact; without it the same stiff box breaks."""
    from lerobot_lvtg.sim.rollout import make_controller

    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        env.reset(seed=0, options={"params": FRAGILE})
        ctl = make_controller(env, "expert", 0, centre_by_touch=centre_by_touch)
        ctl.reset()
        ctl.y_error = 0.003  # fixed instead of the per-episode draw
        physics = env.sim_task.physics
        offset_at_lift = None
        while True:
            _, _, terminated, truncated, info = env.step(ctl.act())
            if ctl.lift_start is not None and offset_at_lift is None:
                offset_at_lift = abs(physics.hand_pos()[1] - physics.object_pos()[1])
            if terminated or truncated:
                break
    finally:
        env.close()
    if centre_by_touch:
        assert info["is_success"] and info["damage_count"] == 0
        assert offset_at_lift < 0.001
    else:
        assert info["failure"] == "damage"


def test_expert_stops_closing_while_one_pad_pushes_alone():
    """With a 3 mm y error the nearer pad touches first: on every closing step where the pads' forces (read
    from the physics before the step) differ by more than CENTRE_HOLD, the grip command stays where it was."""
    from lerobot_lvtg.sim.rollout import make_controller

    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        env.reset(seed=0, options={"params": FRAGILE})
        ctl = make_controller(env, "expert", 0)
        ctl.reset()
        ctl.y_error = 0.003
        physics = env.sim_task.physics
        held, closed, previous = 0, 0, None
        while True:
            normal = physics.pad_normal_forces()
            action = ctl.act()
            if previous is not None and ctl.lift_start is None and normal.max() > 0:
                if abs(normal[0] - normal[1]) > ctl.CENTRE_HOLD:
                    assert action[3] == previous[3]
                    held += 1
                else:
                    closed += action[3] < previous[3]
            previous = action
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    finally:
        env.close()
    assert held > 0 and closed > 0 and info["is_success"]

"""The stale-touch expert diagnostic: touch readings refreshed only every N control steps."""

import numpy as np
import pytest

from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.metrics import wilson_interval
from lerobot_lvtg.sim.rollout import run_episode, run_episodes

SEEDS = range(2_000_000, 2_000_006)


@pytest.mark.parametrize("task", ["fragile_grasp", "wipe", "pour"])
def test_refresh_every_step_is_the_plain_expert_episode_for_episode(task):
    env = LVTGSimEnv(task, obs_type="agent_pos")
    try:
        for seed in SEEDS[:3]:
            plain, frames = run_episode(env, "expert", seed, record=True)
            fresh, frames_fresh = run_episode(env, "expert", seed, record=True, touch_refresh_steps=1)
            assert plain == fresh
            np.testing.assert_array_equal(frames["action"], frames_fresh["action"])
    finally:
        env.close()


def test_stale_touch_changes_the_expert_only_through_what_it_reads():
    """With N = 3 the grasp commands before contact are the plain expert's (touch reads 0 N either way);
    they part only once contact forces appear."""
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        _, plain = run_episode(env, "expert", 2_000_010, record=True)
        _, stale = run_episode(env, "expert", 2_000_010, record=True, touch_refresh_steps=3)
    finally:
        env.close()
    first_diff = int(
        np.argmax(
            np.any(plain["action"][: len(stale["action"])] != stale["action"][: len(plain["action"])], axis=1)
        )
    )
    assert first_diff > 30  # reach (15) + descend (15) do not read touch
    assert not np.array_equal(plain["action"], stale["action"])


def test_touch_that_never_refreshes_crushes_a_stiff_box():
    """Touch frozen at the first step (no contact, 0 N) never reaches the expert's target force, so it keeps
    closing until the box breaks: damage on every stiff box, none with fresh touch."""
    stiff = {"x": 0.0, "y": 0.0, "width": 0.036, "stiffness": 1500.0, "f_break": 2.5}
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        outcomes = {}
        for refresh in (1, 1000):
            env.reset(seed=0, options={"params": stiff})
            original_reset = env.reset
            env.reset = lambda seed=None, options=None, _r=original_reset: _r(
                seed=seed, options={"params": stiff}
            )
            try:
                outcomes[refresh] = run_episode(env, "expert", 3, touch_refresh_steps=refresh)[0]
            finally:
                env.reset = original_reset
    finally:
        env.close()
    assert outcomes[1].success and outcomes[1].damage_count == 0
    assert outcomes[1000].damage_count == 1 and outcomes[1000].failure == "damage"


def test_touch_refresh_must_be_positive():
    with pytest.raises(ValueError, match="refresh_steps"):
        run_episodes("fragile_grasp", "expert", [0], touch_refresh_steps=0)


def test_wilson_interval_against_published_values():
    # Reference values of the Wilson score interval (z = 1.96).
    np.testing.assert_allclose(wilson_interval(0, 10), (0.0, 0.2775), atol=1e-4)
    np.testing.assert_allclose(wilson_interval(8, 10), (0.4902, 0.9433), atol=1e-4)
    np.testing.assert_allclose(wilson_interval(40, 50), (0.6696, 0.8876), atol=1e-4)
    assert wilson_interval(50, 50)[1] == pytest.approx(1.0)


def test_wilson_interval_contains_the_rate_even_at_zero_and_one():
    """Every interval contains its own success rate, exactly at 0 and n successes too (rounding used to put
    the upper bound of 10 / 10 a hair below 1.0, which broke the learning-curve plot's error bars)."""
    for n in range(1, 201):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert lo <= k / n <= hi, (k, n)
    assert wilson_interval(10, 10)[1] == 1.0 and wilson_interval(0, 10)[0] == 0.0


def test_sim_eval_runs_the_expert_with_its_position_diagnostics(tmp_path):
    """`lvtg-sim-eval --expert_position_error --expert_centre_by_touch` evaluates exactly the expert that
    `run_episodes` builds with those settings, and records them; the defaults are the expert's own."""
    from lerobot_lvtg.scripts.lvtg_sim_eval import SimEvalConfig, run
    from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig

    seeds = range(2_000_020, 2_000_024)
    cfg = SimEvalConfig(
        env=LVTGSimEnvConfig(task="fragile_grasp"), n_episodes=len(seeds), seed=seeds[0],
        expert_position_error=0.004, expert_centre_by_touch=False, output_path=str(tmp_path / "m.json"),
    )  # fmt: skip
    metrics = run(cfg)
    direct = run_episodes("fragile_grasp", "expert", seeds, position_error=0.004, centre_by_touch=False)
    assert metrics["completion_rate"] == np.mean([r.success for r in direct])
    assert metrics["damage_count"] == sum(r.damage_count for r in direct)
    assert metrics["expert_position_error"] == 0.004 and metrics["expert_centre_by_touch"] is False
    default = run(SimEvalConfig(env=LVTGSimEnvConfig(task="fragile_grasp"), n_episodes=2, seed=seeds[0]))
    plain = run_episodes("fragile_grasp", "expert", seeds[:2])
    assert default["completion_rate"] == np.mean([r.success for r in plain])
    assert "expert_position_error" not in default

"""`lvtg-sim-eval --trace_path`: one JSON line per control step, equal to an independent replay."""

import json

import numpy as np

from lerobot_lvtg.scripts.lvtg_sim_eval import SimEvalConfig, run
from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig
from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.rollout import run_episode


def test_expert_trace_matches_a_replay_of_the_same_seeds(tmp_path):
    trace_path = tmp_path / "trace.jsonl"
    cfg = SimEvalConfig(
        env=LVTGSimEnvConfig(task="fragile_grasp"), n_episodes=2, seed=7, trace_path=str(trace_path)
    )
    metrics = run(cfg)
    records = [json.loads(line) for line in trace_path.read_text().splitlines()]
    env = LVTGSimEnv("fragile_grasp", obs_type="agent_pos")
    try:
        for seed in (7, 8):
            mine = [r for r in records if r["seed"] == seed]
            result, frames = run_episode(env, "expert", seed, record=True)
            assert [r["step"] for r in mine] == list(range(1, result.steps + 1))
            np.testing.assert_allclose([r["action"] for r in mine], frames["action"], atol=1e-6)
            # The state after step t is the observation before step t + 1.
            np.testing.assert_allclose([r["state"] for r in mine[:-1]], frames["agent_pos"][1:], atol=1e-6)
            assert mine[-1]["failure"] == result.failure
            assert sum(r["slip"] for r in mine) == result.slip_count
            # The expert squeezes to its target between the slip and break forces, and lifts.
            peak = max(min(r["pad_normal"]) for r in mine)
            assert 0.9 < peak < 2.5
    finally:
        env.close()
    assert metrics["episodes"] == 2


def test_no_trace_file_without_the_option(tmp_path):
    cfg = SimEvalConfig(env=LVTGSimEnvConfig(task="wipe"), n_episodes=1, output_path=str(tmp_path / "m.json"))
    run(cfg)
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]

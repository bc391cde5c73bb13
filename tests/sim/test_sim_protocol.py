"""The sim protocol's pieces that need no training: budgets, execution modes, reuse, pooled intervals."""

import sys

import pytest

from lerobot_lvtg.sim.protocol import ProtocolBudget, execution_args, pooled_completion, run_command


def test_execution_modes_become_lvtg_sim_eval_overrides():
    assert execution_args("ensemble:0.01") == [
        "--policy.temporal_ensemble_coeff=0.01",
        "--policy.n_action_steps=1",
    ]
    assert execution_args("steps:5") == ["--policy.temporal_ensemble_coeff=null", "--policy.n_action_steps=5"]
    for bad in ("steps:0", "steps:x", "chunks:3", "ensemble"):
        with pytest.raises(ValueError, match="execution mode"):
            execution_args(bad)


def test_budget_policy_args_carry_execution_and_relative_targets():
    args = ProtocolBudget(tasks=["wipe"], variants=["raw"]).policy_args()
    assert "--policy.temporal_ensemble_coeff=0.01" in args and "--policy.n_action_steps=1" in args
    assert "--policy.relative_action_joints=[gripper]" in args
    open_loop = ProtocolBudget(temporal_ensemble_coeff=None, n_action_steps=5, relative_action_joints=[])
    assert "--policy.temporal_ensemble_coeff=null" in open_loop.policy_args()
    assert "--policy.relative_action_joints=[]" in open_loop.policy_args()
    with pytest.raises(ValueError, match="n_action_steps=1"):
        ProtocolBudget(n_action_steps=5)
    with pytest.raises(ValueError, match="curve_points"):
        ProtocolBudget(train_steps=10, curve_points=3)


def test_run_command_reuses_an_existing_output(tmp_path):
    log = tmp_path / "log.txt"
    marker = tmp_path / "ran"
    cmd = [sys.executable, "-c", f"open({str(marker)!r}, 'w').write('x')"]
    assert run_command(cmd, log, reuse=tmp_path / "missing") > 0 and marker.exists()
    marker.unlink()
    assert run_command(cmd, log, reuse=log) == 0.0 and not marker.exists()
    assert "(reusing" in log.read_text()


def test_pooled_completion_sums_episodes_before_the_interval():
    pooled = pooled_completion(
        [{"episodes": 10, "completion_rate": 0.8}, {"episodes": 40, "completion_rate": 0.8}]
    )
    assert (pooled["successes"], pooled["episodes"]) == (40, 50)
    assert pooled["ci95"] == pytest.approx([0.6696, 0.8876], abs=1e-4)

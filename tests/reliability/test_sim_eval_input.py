"""`lvtg-sim-eval` and `lvtg-train` refusals: one line naming the option or folder, exit status 2."""

import pytest

from lerobot_lvtg.scripts import lvtg_sim_eval, lvtg_train


def test_missing_policy_folder_is_named(run_cli, tmp_path):
    missing = tmp_path / "no_such_run" / "pretrained_model"
    code, last, out = run_cli(lvtg_sim_eval.main, f"--policy.path={missing}")
    assert code == 2 and last.startswith("lvtg-sim-eval: error:") and str(missing) in last
    assert "HFValidationError" not in out and "Traceback" not in out


@pytest.mark.parametrize(
    ("args", "reason"),
    [
        (["--touch_refresh_steps=0"], "`touch_refresh_steps` must be >= 1, got 0"),
        (
            ["--controller=blind", "--touch_refresh_steps=5"],
            "`touch_refresh_steps` applies to `controller=expert`",
        ),
        (
            ["--controller=blind", "--expert_centre_by_touch=true"],
            "`expert_centre_by_touch` applies to `controller=expert`",
        ),
        (
            ["--env.task=wipe", "--expert_position_error=0.002", "--n_episodes=1"],
            "apply to the grasping tasks ['fragile_grasp', 'pour']; got env.task='wipe'",
        ),
        (
            ["--expert_position_error=-0.001", "--n_episodes=1"],
            "`expert_position_error` must be >= 0 m, got -0.001",
        ),
    ],
)
def test_expert_diagnostic_options_are_checked(run_cli, args, reason):
    code, last, _ = run_cli(lvtg_sim_eval.main, *args)
    assert code == 2 and reason in last


def test_lvtg_train_reports_a_bad_policy_option_in_one_line(run_cli, tmp_path):
    code, last, out = run_cli(
        lvtg_train.main, "--policy.type=act_lvtg", "--policy.tactile_mode=rawr", "--dataset.repo_id=local/x",
        f"--output_dir={tmp_path / 'run'}",
    )  # fmt: skip
    assert code == 2 and last.startswith("lvtg-train: error:") and "tactile_mode" in last and "rawr" in last
    assert not (tmp_path / "run").exists()

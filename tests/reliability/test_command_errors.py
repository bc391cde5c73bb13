"""The shared refusal: the reason as the last line, exit status 2 for a usage error, the traceback only on
request; the same for `lerobot-train --policy.type=act_lvtg`."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_lvtg.scripts import lvtg_sim_eval, lvtg_sim_generate
from lerobot_lvtg.utils.errors import UsageError, call_command, command, usage_reason


@pytest.fixture(scope="module")
def act_lvtg_checkpoint(tmp_path_factory) -> Path:
    """A policy folder holding only an `act_lvtg` config.json (what `--policy.path` parses)."""
    from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig

    path = tmp_path_factory.mktemp("ckpt") / "pretrained_model"
    path.mkdir()
    ACTLVTGConfig()._save_pretrained(path)
    return path


def test_post_init_error_is_the_last_line_with_status_2(run_cli):
    code, last, out = run_cli(lvtg_sim_generate.main, "--num_workers=0")
    assert code == 2
    assert last == "lvtg-sim-generate: error: `num_workers` must be >= 1, got 0"
    assert "Couldn't instantiate" not in out and "Traceback" not in out


def test_undecodable_value_names_the_field(run_cli):
    code, last, _ = run_cli(lvtg_sim_generate.main, "--dataset.num_episodes=abc")
    assert (
        code == 2
        and last == "lvtg-sim-generate: error: `dataset.num_episodes`: Couldn't parse 'abc' into an int"
    )


def test_nested_policy_option_error_reaches_the_last_line(run_cli, act_lvtg_checkpoint):
    code, last, out = run_cli(
        lvtg_sim_eval.main,
        f"--policy.path={act_lvtg_checkpoint}",
        "--policy.tactile_mode=rawr",
        name="lvtg-sim-eval",
    )
    assert code == 2
    assert last.startswith("lvtg-sim-eval: error: `tactile_mode` must be one of") and "'rawr'" in last
    assert "Traceback" not in out


def test_unknown_option_is_argparse_status_2(run_cli):
    code, last, _ = run_cli(lvtg_sim_generate.main, "--no_such_option=1")
    assert code == 2 and "unrecognized arguments: --no_such_option=1" in last


@pytest.mark.parametrize("how", ["env", "flag"])
def test_debug_shows_the_traceback_and_keeps_the_last_line(run_cli, monkeypatch, how):
    args = ["--num_workers=0"]
    if how == "env":
        monkeypatch.setenv("LVTG_DEBUG", "1")
    else:
        monkeypatch.delenv("LVTG_DEBUG", raising=False)
        args.append("--debug")
    code, last, out = run_cli(lvtg_sim_generate.main, *args)
    assert code == 2 and "Traceback" in out
    assert last == "lvtg-sim-generate: error: `num_workers` must be >= 1, got 0"


def test_internal_errors_are_one_line_with_status_1(run_cli, monkeypatch):
    monkeypatch.delenv("LVTG_DEBUG", raising=False)

    @command("lvtg-demo-bug")
    def broken():
        {}["missing"]

    code, last, out = run_cli(broken)
    assert (
        code == 1 and last == "lvtg-demo-bug: error: KeyError: 'missing' (set LVTG_DEBUG=1 for the traceback)"
    )
    assert "Traceback" not in out


def test_usage_error_anywhere_in_the_chain_is_the_reason():
    try:
        try:
            raise UsageError("`frames`: folder x/ holds no PNG files")
        except UsageError as e:
            raise RuntimeError("wrapped") from e
    except RuntimeError as e:
        assert usage_reason(e) == "`frames`: folder x/ holds no PNG files"
    assert usage_reason(RuntimeError("a bug")) is None


def test_success_returns_zero_and_keyboard_interrupt_130(capsys):
    assert call_command(lambda: None, "lvtg-x") == 0

    def interrupted():
        raise KeyboardInterrupt

    assert call_command(interrupted, "lvtg-x") == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == "lvtg-x: interrupted"


def test_lerobot_train_act_lvtg_argument_error_is_the_last_line(tmp_path):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    env.pop("LVTG_DEBUG", None)
    train = Path(sys.executable).with_name("lerobot-train")
    args = ["--policy.type=act_lvtg", "--policy.tactile_mode=rawr", "--dataset.repo_id=local/x",
            f"--output_dir={tmp_path / 'out'}"]  # fmt: skip
    proc = subprocess.run([str(train), *args], env=env, capture_output=True, text=True, cwd=tmp_path)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2, proc.stderr
    assert last.startswith("lerobot-train: error: `tactile_mode` must be one of") and "'rawr'" in last
    assert "Traceback" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    # LeRobot's own errors keep LeRobot's wording and status.
    proc = subprocess.run([str(train), "--policy.type=act_lvtg", "--steps=abc", "--dataset.repo_id=local/x"],
                          env=env, capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert (
        proc.returncode == 1
        and proc.stderr.strip().splitlines()[-1] == "error: `steps`: Couldn't parse 'abc' into an int"
    )

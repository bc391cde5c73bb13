"""`lvtg-demo` (the README's main job) on tiny configurations: stages run, results are consistent."""

import json
import math
import sys

import pytest

from lerobot_lvtg.scripts import lvtg_demo


def test_demo_runs_and_reports(tmp_path, monkeypatch, capsys):
    out = tmp_path / "demo"
    argv = [
        "lvtg-demo",
        "--data=synthetic",
        f"--output_dir={out}",
        "--num_episodes=3",
        "--episode_length=16",
        "--held_out_episodes=1",
        "--policy_steps=2",
        "--policy_batch_size=4",
        "--variants=[none]",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    results = lvtg_demo.demo()
    printed = capsys.readouterr().out
    assert "synthetic" in printed and "ACT (vision-only)" in printed
    saved = json.loads((out / "demo_results.json").read_text())
    vision = saved["policies"]["none"]
    assert vision == results["policies"]["none"]
    assert all(math.isfinite(vision[k]) for k in ("l1_loss", "action_mae", "train_l1_loss"))
    assert vision["action_mae_touch_shuffled"] is None  # no touch to shuffle
    assert (out / "policy_none" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
    # The stage logs are kept; a folder that is not a previous demo run is never deleted.
    assert "lerobot_train_none.log" in {p.name for p in (out / "logs").iterdir()}
    other = tmp_path / "not_a_demo"
    other.mkdir()
    monkeypatch.setattr(sys, "argv", ["lvtg-demo", f"--output_dir={other}"])
    with pytest.raises(FileExistsError, match="overwrite"):
        lvtg_demo.demo()


def test_demo_sim_prints_the_papers_table(tmp_path, monkeypatch, capsys):
    """`--data=sim` (the default) runs the protocol on a tiny budget; the expert row is lvtg-sim-eval's."""
    from lerobot_lvtg.scripts import lvtg_sim_eval
    from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig

    out = tmp_path / "demo_sim"
    argv = [
        "lvtg-demo",
        f"--output_dir={out}",
        "--sim_demos=2",
        "--sim_train_steps=2",
        "--sim_eval_episodes=2",
        "--sim_blind_tune_episodes=1",
        "--policy_batch_size=4",
        "--variants=[none]",
        "--sim_heldout_demos=1",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    results = lvtg_demo.demo()
    printed = capsys.readouterr().out
    # The demo's own rows (the benchmark's learning curve printed after the verdict has a seed column).
    cells = [line.split("|") for line in printed.splitlines() if line.startswith("| fragile_grasp |")]
    rows = {c[2].strip() for c in cells if not c[2].strip().isdigit()}
    assert rows == {"ACT (vision)", "expert (touch)", "best blind constant"}
    # Two policy steps learn nothing: the demo says so and points at the benchmark that measures it.
    assert "No learned policy completes the task above the best blind constant" in printed
    assert "--preset cpu" in printed
    offline_rows = [
        line for line in printed.splitlines() if line.startswith("| fragile_grasp | ACT (vision) |")
    ]
    assert len(offline_rows) == 2  # the closed-loop row and the held-out action-error row
    saved = json.loads((out / "demo_results.json").read_text())
    table_md = (out / "demo_table.md").read_text()
    own_rows = [line for line in table_md.splitlines() if line.startswith("| fragile_grasp |")]
    assert (
        sum(not line.split("|")[2].strip().isdigit() for line in own_rows) == 4
    )  # 3 closed-loop + 1 offline
    seed_rows = saved["per_seed"]["fragile_grasp"]["0"]["rows"]
    assert set(seed_rows) == {"none", "expert", "blind"}
    for row in seed_rows.values():
        assert 0.0 <= row["completion_rate"] <= 1.0 and row["episodes"] == 2
    # Independent expectation: lvtg-sim-eval's own result for the expert on the same seeds.
    monkeypatch.setattr(sys, "argv", ["lvtg-sim-eval"])
    expert = lvtg_sim_eval.run(
        lvtg_sim_eval.SimEvalConfig(
            env=LVTGSimEnvConfig(task="fragile_grasp"), controller="expert", n_episodes=2
        )
    )
    for key in ("completion_rate", "slip_count", "damage_count"):
        assert seed_rows["expert"][key] == expert[key]
    assert saved["summary"]["fragile_grasp"]["expert"]["completion_rate"]["mean"] == expert["completion_rate"]
    assert results["table_markdown"] == saved["table_markdown"]
    offline = saved["per_seed"]["fragile_grasp"]["0"]["offline"]["none"]
    assert offline["action_names"] == ["hand_x", "hand_y", "hand_z", "gripper"]
    assert offline["action_mae_touch_shuffled"] is None  # vision-only: no touch to shuffle
    assert (
        saved["offline_summary"]["fragile_grasp"]["none"]["gripper_mae"]["mean"]
        == offline["action_mae_per_dim"][-1]
    )

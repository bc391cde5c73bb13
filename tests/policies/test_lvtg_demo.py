"""`lvtg-demo` (the README's main job) on a tiny configuration: stages run, results are consistent."""

import json
import math
import sys

import pytest

from lerobot_lvtg.scripts import lvtg_demo


def test_demo_runs_and_reports(tmp_path, monkeypatch, capsys):
    out = tmp_path / "demo"
    argv = [
        "lvtg-demo",
        f"--output_dir={out}",
        "--num_episodes=3",
        "--episode_length=16",
        "--held_out_episodes=1",
        "--policy_steps=2",
        "--policy_batch_size=4",
        "--variants=[vision]",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    results = lvtg_demo.demo()
    printed = capsys.readouterr().out
    assert "synthetic" in printed and "ACT (vision-only)" in printed
    saved = json.loads((out / "demo_results.json").read_text())
    vision = saved["policies"]["vision"]
    assert vision == results["policies"]["vision"]
    assert all(math.isfinite(vision[k]) for k in ("l1_loss", "action_mae", "train_l1_loss"))
    assert vision["action_mae_touch_shuffled"] is None  # no touch to shuffle
    assert (
        out / "policy_vision" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    ).is_file()
    # The stage logs are kept; a folder that is not a previous demo run is never deleted.
    assert "lerobot_train_vision.log" in {p.name for p in (out / "logs").iterdir()}
    other = tmp_path / "not_a_demo"
    other.mkdir()
    monkeypatch.setattr(sys, "argv", ["lvtg-demo", f"--output_dir={other}"])
    with pytest.raises(FileExistsError, match="overwrite"):
        lvtg_demo.demo()

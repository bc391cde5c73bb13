"""`lvtg-sim-generate --overwrite=true`: the old dataset is replaced only by a complete new one, and a folder
that is not a dataset is never touched."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from lerobot.datasets.lerobot_dataset import LeRobotDataset
from reliability_helpers import tree_checksums

from lerobot_lvtg.scripts import lvtg_sim_generate
from lerobot_lvtg.scripts.lvtg_sim_generate import main

SMALL = ["--env.task=fragile_grasp", "--env.image_size=32", "--dataset.num_episodes=1", "--num_workers=1"]


def _fake_dataset(root: Path) -> None:
    """A folder that passes for a LeRobot dataset (what `--overwrite` may replace) with recognisable content."""
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v3.0", "old": True}))
    (root / "data.bin").write_bytes(os.urandom(256))


def test_overwrite_refuses_a_folder_that_is_not_a_dataset(tmp_path, run_cli):
    root = tmp_path / "my_files"
    root.mkdir()
    (root / "thesis.tex").write_text("irreplaceable")
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(main, f"--dataset.root={root}", "--overwrite=true", *SMALL)
    assert code == 2
    assert str(root) in last and "not a LeRobot dataset" in last
    assert tree_checksums(tmp_path) == before


def test_existing_root_without_overwrite_is_refused(tmp_path, run_cli):
    root = tmp_path / "ds"
    _fake_dataset(root)
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(main, f"--dataset.root={root}", *SMALL)
    assert code == 2 and str(root) in last and "--overwrite=true" in last
    assert tree_checksums(tmp_path) == before


def test_a_failing_run_leaves_the_old_dataset_as_it_was(tmp_path, run_cli, monkeypatch):
    root = tmp_path / "ds"
    _fake_dataset(root)
    before = tree_checksums(tmp_path)

    def dies_mid_episode(shard, progress=None):
        Path(shard["root"]).mkdir(parents=True)
        (Path(shard["root"]) / "half_written").write_bytes(b"x")
        raise RuntimeError("simulated crash while writing episodes")

    monkeypatch.setattr(lvtg_sim_generate, "write_shard", dies_mid_episode)
    code, last, _ = run_cli(main, f"--dataset.root={root}", "--overwrite=true", *SMALL)
    assert code == 1 and "simulated crash" in last
    assert tree_checksums(tmp_path) == before  # no temp folder left, the old dataset untouched


def test_overwrite_replaces_the_dataset_with_the_new_one_and_uses_the_codec(tmp_path, run_cli):
    root = tmp_path / "ds"
    _fake_dataset(root)
    code, _, _ = run_cli(main, f"--dataset.root={root}", "--overwrite=true", "--dataset.vcodec=h264", *SMALL)
    assert code == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # nothing left beside it
    assert not (root / "data.bin").exists()
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.front"]["info"]["video.codec"] == "h264"
    assert LeRobotDataset("local/lvtg_sim", root=root).meta.total_episodes == 1


def test_unknown_codec_is_refused_before_anything_is_written(tmp_path, run_cli):
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(main, f"--dataset.root={tmp_path / 'ds'}", "--dataset.vcodec=h265x", *SMALL)
    assert code == 2 and "`dataset.vcodec`" in last and "h265x" in last
    assert tree_checksums(tmp_path) == before


def test_unknown_noise_action_name_is_refused_before_anything_is_written(tmp_path, run_cli):
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(
        main, f"--dataset.root={tmp_path / 'ds'}", '--action_noise_std={"z": 0.001}', *SMALL
    )
    assert code == 2 and "`action_noise_std`" in last and "'z'" in last and "hand_z" in last
    assert tree_checksums(tmp_path) == before


def _killed_run(root: Path, tmp_path: Path) -> None:
    """Start `lvtg-sim-generate --overwrite=true` on `root` and SIGKILL it once its temp folder exists."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": "osmesa"}
    args = [
        f"--dataset.root={root}",
        "--overwrite=true",
        "--dataset.num_episodes=50",
        *SMALL[:2],
        "--num_workers=1",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "lerobot_lvtg.scripts.lvtg_sim_generate", *args],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        temp = root.parent / f".{root.name}.tmp-{proc.pid}"
        while proc.poll() is None and not (temp / "dataset" / "meta").exists():
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_a_killed_run_keeps_the_old_dataset_and_the_next_run_cleans_up(tmp_path, run_cli):
    root = tmp_path / "ds"
    _fake_dataset(root)
    before = tree_checksums(root)
    _killed_run(root, tmp_path)
    assert tree_checksums(root) == before
    assert any(p.name.startswith(".ds.tmp-") for p in tmp_path.iterdir())  # what the kill left
    # The next run removes the dead run's temp folder (and refuses, without --overwrite, as before).
    code, _, _ = run_cli(main, f"--dataset.root={root}", *SMALL)
    assert code == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"] and tree_checksums(root) == before

"""`lvtg-inspect`: option values that would be ignored are refused, a missing dataset folder is named (and not
created), and one finger's broken calibration does not make the other invalid."""

import json

import pytest
from reliability_helpers import tree_checksums

from lerobot_lvtg.datasets.synthetic import SyntheticLVTGSpec, build_synthetic_dataset
from lerobot_lvtg.scripts.lvtg_inspect import main


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("inspect") / "dataset"
    return build_synthetic_dataset(root, SyntheticLVTGSpec(num_episodes=2, episode_length=8))


@pytest.mark.parametrize(
    "option, field",
    [("--num_timestamps=-2", "num_timestamps"), ("--num_timestamps=0", "num_timestamps"),
     ("--episode=-1", "episode"), ("--contact_threshold=nan", "contact_threshold")],
)  # fmt: skip
def test_bad_option_values_are_refused(small_dataset, tmp_path, run_cli, option, field):
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(
        main, "--dataset.repo_id=local/lvtg_synthetic", f"--dataset.root={small_dataset.root}", option,
        f"--output={tmp_path / 'sheet.png'}",
    )  # fmt: skip
    assert code == 2 and last.startswith(f"lvtg-inspect: error: `{field}` must be")
    assert tree_checksums(tmp_path) == before


def test_episode_out_of_range_is_refused(small_dataset, tmp_path, run_cli):
    code, last, _ = run_cli(
        main, "--dataset.repo_id=local/lvtg_synthetic", f"--dataset.root={small_dataset.root}", "--episode=7",
        f"--output={tmp_path / 'sheet.png'}",
    )  # fmt: skip
    assert code == 2 and last == "lvtg-inspect: error: `episode` 7 is out of range (2 episodes)"
    assert not (tmp_path / "sheet.png").exists()


def test_missing_dataset_root_is_named_and_not_created(tmp_path, run_cli):
    missing = tmp_path / "no_such_dataset"
    before = tree_checksums(tmp_path)
    code, last, out = run_cli(main, "--dataset.repo_id=local/x", f"--dataset.root={missing}")
    assert code == 2 and last == f"lvtg-inspect: error: `dataset.root`: folder {missing} does not exist"
    assert "huggingface.co" not in out
    assert tree_checksums(tmp_path) == before  # no empty folder left behind


def test_a_folder_that_is_not_a_dataset_is_named(tmp_path, run_cli):
    (tmp_path / "notes").mkdir()
    code, last, _ = run_cli(main, "--dataset.repo_id=local/x", f"--dataset.root={tmp_path / 'notes'}")
    assert code == 2 and str(tmp_path / "notes") in last and "not a LeRobot dataset" in last


def test_only_the_edited_finger_is_reported_invalid(tmp_path, run_cli):
    ds = build_synthetic_dataset(tmp_path / "ds", SyntheticLVTGSpec(num_episodes=2, episode_length=8))
    right = ds.root / "meta" / "lvtg_calibration" / "tactile_right.json"
    data = json.loads(right.read_text())
    data["alpha"] = float(data["alpha"]) + 0.1  # edited by hand: the hash in the index no longer matches
    right.write_text(json.dumps(data))
    code, _, _ = run_cli(
        main, "--dataset.repo_id=local/lvtg_synthetic", f"--dataset.root={ds.root}",
        f"--output={tmp_path / 'sheet.png'}", f"--json_path={tmp_path / 'summary.json'}",
    )  # fmt: skip
    assert code == 0
    by_camera = {t["camera"]: t for t in json.loads((tmp_path / "summary.json").read_text())["tactile"]}
    assert by_camera["tactile_left"]["calibration"] == "present"
    assert by_camera["tactile_left"]["contact_frames"] is not None  # still usable
    status = by_camera["tactile_right"]["calibration"]
    assert status.startswith("invalid:") and "tactile_right" in status and "tactile_left" not in status


def test_unwritable_output_folder_is_named(small_dataset, tmp_path, run_cli, monkeypatch):
    import os

    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode: False if str(p) == str(locked) else real_access(p, mode)
    )
    code, last, _ = run_cli(
        main, "--dataset.repo_id=local/lvtg_synthetic", f"--dataset.root={small_dataset.root}",
        f"--output={locked / 'sheet.png'}",
    )  # fmt: skip
    assert code == 2 and last == f"lvtg-inspect: error: `output`: folder {locked} is not writable"
    assert list(locked.iterdir()) == []

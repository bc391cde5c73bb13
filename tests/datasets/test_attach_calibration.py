"""`lvtg-attach-calibration`: calibrations stored with a dataset that had none, checked against its frames."""

import shutil
import sys

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from lerobot_lvtg.datasets.synthetic import TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY
from lerobot_lvtg.datasets.tactile_calibration import (
    dataset_calibration_dir,
    load_dataset_calibrations,
    load_dataset_representations,
)
from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
from lerobot_lvtg.policies.act_lvtg.processor_act_lvtg import make_tactile_enhance_step
from lerobot_lvtg.scripts import lvtg_attach_calibration
from lerobot_lvtg.tactile.calibration import TactileCalibration


@pytest.fixture
def bare_dataset(synthetic_dataset, tmp_path):
    """A copy of the synthetic dataset without its calibrations, and those calibrations as loose files."""
    root = tmp_path / "stock_recording"
    shutil.copytree(synthetic_dataset.root, root)
    files = {}
    for name, cal in load_dataset_calibrations(root).items():
        files[name] = tmp_path / "calib" / f"{name}.json"
        cal.replace(reference_file=f"{name}_ref.png").save(files[name])
    shutil.rmtree(dataset_calibration_dir(root))
    return root, files


def _run(monkeypatch, *args):
    monkeypatch.setattr(sys, "argv", ["lvtg-attach-calibration", *args])
    return lvtg_attach_calibration.main.run()


def test_attached_calibrations_are_found_by_the_policy_preprocessor(bare_dataset, monkeypatch):
    root, files = bare_dataset
    meta = LeRobotDatasetMetadata("local/stock", root=root)
    cfg = ACTLVTGConfig(tactile_mode="raw", device="cpu")
    cfg.input_features = dict.fromkeys((TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY))
    assert make_tactile_enhance_step(cfg, meta) is None  # nothing to enhance with yet
    mapping = "{" + ", ".join(f"{n}: {p}" for n, p in files.items()) + "}"
    assert (
        _run(
            monkeypatch,
            "--dataset.repo_id=local/stock",
            f"--dataset.root={root}",
            f"--calibrations={mapping}",
        )
        == 0
    )
    stored = load_dataset_calibrations(root)
    assert set(stored) == set(files)
    for name, path in files.items():
        np.testing.assert_array_equal(stored[name].reference, TactileCalibration.load(path).reference)
    assert load_dataset_representations(root) == dict.fromkeys(files, "rectified")
    step = make_tactile_enhance_step(cfg, meta)
    assert step is not None and set(step.get_config()["calibrations"]) == {
        TACTILE_LEFT_KEY,
        TACTILE_RIGHT_KEY,
    }
    # Attaching the same files again is a no-op; a different one needs --overwrite.
    assert (
        _run(
            monkeypatch,
            "--dataset.repo_id=local/stock",
            f"--dataset.root={root}",
            f"--calibrations={mapping}",
        )
        == 0
    )
    other = files["tactile_left"].with_name("other.json")
    TactileCalibration.load(files["tactile_left"]).replace(alpha=0.3).save(other)
    args = [
        "--dataset.repo_id=local/stock",
        f"--dataset.root={root}",
        f"--calibrations={{tactile_left: {other}}}",
    ]
    assert _run(monkeypatch, *args) == 2
    assert _run(monkeypatch, *args, "--overwrite=true") == 0
    assert load_dataset_calibrations(root)["tactile_left"].alpha == pytest.approx(0.3)


def test_a_calibration_of_another_size_or_camera_is_refused(bare_dataset, monkeypatch, capsys):
    root, files = bare_dataset
    wrong = files["tactile_left"].with_name("wrong.json")
    TactileCalibration.identity(roi_size=(80, 60)).save(wrong)
    base = ["--dataset.repo_id=local/stock", f"--dataset.root={root}"]
    assert _run(monkeypatch, *base, f"--calibrations={{tactile_left: {wrong}}}") == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert "tactile_left" in last and "64x48" in last and "80x60" in last
    assert _run(monkeypatch, *base, f"--calibrations={{wrist: {files['tactile_left']}}}") == 2
    assert "'wrist' is not an image feature" in capsys.readouterr().err
    raw = ["--representation=raw", f"--calibrations={{tactile_left: {files['tactile_left']}}}"]
    assert _run(monkeypatch, *base, "--representation=sharpened", raw[1]) == 2
    assert not dataset_calibration_dir(root).exists()  # nothing was written by the refusals

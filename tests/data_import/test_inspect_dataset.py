"""`lvtg-inspect`: tactile summary and contact sheet, checked against the synthetic dataset's ground truth."""

import json
import sys

import cv2
import h5py
import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_lvtg.data_import.hdf5 import HDF5ImportConfig, import_hdf5
from lerobot_lvtg.data_import.writer import ImportDatasetConfig
from lerobot_lvtg.datasets.inspection import (
    SHEET_LABEL_HEIGHT,
    _storage,
    contact_sheet,
    inspect_dataset,
)
from lerobot_lvtg.datasets.synthetic import FRONT_KEY, TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY, generate_episode
from lerobot_lvtg.datasets.tactile_calibration import (
    dataset_calibration_dir,
    load_dataset_calibrations,
    save_dataset_calibrations,
)


@pytest.fixture(scope="module")
def synthetic_summary(synthetic_dataset):
    return inspect_dataset(synthetic_dataset)


def test_summary_matches_synthetic_ground_truth(synthetic_dataset, synthetic_spec, synthetic_summary):
    s = synthetic_summary
    assert s.num_episodes == synthetic_spec.num_episodes
    assert s.rgb_keys == [FRONT_KEY]
    assert [t.key for t in s.tactile] == [TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY]
    stored = load_dataset_calibrations(synthetic_dataset.root)
    th, tw = synthetic_spec.tactile_size
    for t in s.tactile:
        assert t.shape == (th, tw, 3) and t.lossless and t.storage == "PNG images"
        assert t.calibration == "present" and t.calibration_size_matches and t.has_reference
        assert t.calibration_hash == stored[t.camera].content_hash()
        for ep in range(synthetic_spec.num_episodes):
            contact = generate_episode(synthetic_spec, ep)["contact"]
            energy = np.array(t.contact_energy[ep])
            flagged = energy > s.contact_threshold
            assert t.contact_frames[ep] == int(flagged.sum())
            # No untouched frame is flagged and every clear press (>= 20 % of a full one) is; the first
            # frames of a press darken the gel by less than the sensor noise and may go either way.
            assert not flagged[contact == 0].any(), (t.key, ep, energy.round(2))
            assert flagged[contact >= 0.2].all(), (t.key, ep, energy.round(2), contact.round(2))
            assert (contact >= 0.2).any()
    text = s.format()
    assert "observation.images.tactile_left: 64x48, PNG images (lossless)" in text
    assert "frames with contact" in text
    assert _storage(synthetic_dataset.features[FRONT_KEY]) == ("video av1/yuv420p", False)


def test_contact_sheet_holds_raw_and_enhanced_frames(synthetic_dataset, synthetic_spec):
    from lerobot_lvtg.tactile.enhance import TactileEnhancer

    sheet, frames = contact_sheet(synthetic_dataset, episode=1, num_timestamps=4)
    L = synthetic_spec.episode_length
    assert frames == [0, round((L - 1) / 3), round(2 * (L - 1) / 3), L - 1]
    th, tw = synthetic_spec.tactile_size
    rh, rw = synthetic_spec.rgb_size
    scale_rgb, scale_t = round(96 / rh), round(96 / th)
    row_h = SHEET_LABEL_HEIGHT + max(rh * scale_rgb, th * scale_t)
    assert sheet.shape[0] == 4 * row_h + 3 * 4
    # Row 3, column "tactile_left raw" then "tactile_left enhanced": exact upscaled pixels.
    calib = load_dataset_calibrations(synthetic_dataset.root)["tactile_left"]
    start = int(synthetic_dataset.meta.episodes[1]["dataset_from_index"])
    item = synthetic_dataset[start + frames[2]]
    stored = (item[TACTILE_LEFT_KEY].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    y = 2 * (row_h + 4) + SHEET_LABEL_HEIGHT
    x = 90 + 4 + rw * scale_rgb + 4
    up = lambda img: np.repeat(np.repeat(img, scale_t, 0), scale_t, 1)  # noqa: E731
    np.testing.assert_array_equal(sheet[y : y + th * scale_t, x : x + tw * scale_t], up(stored))
    x2 = x + tw * scale_t + 4
    enhanced = TactileEnhancer(calib.reference, calib.alpha, calib.gain)(stored)
    np.testing.assert_array_equal(sheet[y : y + th * scale_t, x2 : x2 + tw * scale_t], up(enhanced))
    with pytest.raises(ValueError, match="episode"):
        contact_sheet(synthetic_dataset, episode=99)


def test_cli_writes_sheet_and_json(synthetic_dataset, tmp_path, monkeypatch, capsys):
    from lerobot_lvtg.scripts import lvtg_inspect

    out, js = tmp_path / "sheet.png", tmp_path / "summary.json"
    argv = [
        "lvtg-inspect",
        f"--dataset.repo_id={synthetic_dataset.repo_id}",
        f"--dataset.root={synthetic_dataset.root}",
        "--episode=2",
        "--num_timestamps=3",
        f"--output={out}",
        f"--json_path={js}",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    lvtg_inspect.main()
    printed = capsys.readouterr().out
    assert "frames with contact" in printed and str(out) in printed
    expected, _ = contact_sheet(synthetic_dataset, episode=2, num_timestamps=3)
    np.testing.assert_array_equal(cv2.imread(str(out))[..., ::-1], expected)
    content = json.loads(js.read_text())
    assert [t["key"] for t in content["tactile"]] == [TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY]


def test_missing_mismatched_and_tampered_calibration(tmp_path):
    from lerobot_lvtg.tactile.calibration import TactileCalibration

    rng = np.random.default_rng(0)
    with h5py.File(tmp_path / "episode_0.hdf5", "w") as f:
        f.create_dataset("/observations/qpos", data=rng.normal(size=(4, 2)))
        f.create_dataset("/action", data=rng.normal(size=(4, 2)))
        f.create_dataset(
            "/observations/images/tactile_left", data=rng.integers(0, 256, (4, 6, 8, 3), np.uint8)
        )
    dataset_cfg = ImportDatasetConfig(
        repo_id="test/inspect", single_task="t", root=tmp_path / "ds", video=False
    )
    result = import_hdf5(
        HDF5ImportConfig(files=[tmp_path / "episode_0.hdf5"], dataset=dataset_cfg, progress=False)
    )
    ds = LeRobotDataset("test/inspect", root=result.root)
    (t,) = inspect_dataset(ds).tactile
    assert t.calibration == "missing" and t.contact_frames is None and t.episode_frames == {0: 4}

    wrong = TactileCalibration.identity((10, 6), reference=np.zeros((6, 10, 3), np.uint8))
    save_dataset_calibrations(result.root, {"tactile_left": wrong})
    (t,) = inspect_dataset(ds).tactile
    assert t.calibration == "present" and t.calibration_size_matches is False and t.contact_frames is None
    assert "DOES NOT match" in inspect_dataset(ds).format()

    path = dataset_calibration_dir(result.root) / "tactile_left.json"
    content = json.loads(path.read_text())
    content["alpha"] = 0.3  # edited by hand: the stored hash no longer matches
    path.write_text(json.dumps(content))
    (t,) = inspect_dataset(ds).tactile
    assert t.calibration.startswith("invalid:") and "content_hash" in t.calibration

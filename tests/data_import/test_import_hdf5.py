"""HDF5 import: ACT/ALOHA-layout episodes written with h5py, imported, every value compared."""

import cv2
import h5py
import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_lvtg.data_import.errors import DataImportError
from lerobot_lvtg.data_import.hdf5 import HDF5ImportConfig, import_hdf5
from lerobot_lvtg.data_import.writer import CalibrationPaths, ImportDatasetConfig
from lerobot_lvtg.datasets.tactile_enhancement import resolve_tactile_enhancement

HIGH = "observation.images.cam_high"
LEFT = "observation.images.tactile_left"
RIGHT = "observation.images.tactile_right"
H, W = 6, 8


def _episode(rng, length: int) -> dict[str, np.ndarray]:
    return {
        "qpos": rng.normal(size=(length, 4)),
        "qvel": rng.normal(size=(length, 4)),
        "action": rng.normal(size=(length, 4)),
        "cam_high": rng.integers(0, 256, size=(length, H, W, 3), dtype=np.uint8),
        "gel_left": rng.integers(0, 256, size=(length, H, W, 3), dtype=np.uint8),
        "tactile_right": rng.integers(0, 256, size=(length, H, W, 3), dtype=np.uint8),
    }


def _write_aloha(path, ep: dict, compress: dict[str, str] | None = None):
    """ACT's layout; `compress` = {cam: ".jpg"|".png"} stores that camera as zero-padded encoded rows (T, L)
    with the file attribute `compress`, as ALOHA's recorder does (it passes its RGB arrays to OpenCV)."""
    with h5py.File(path, "w") as f:
        f.attrs["sim"] = False
        f.attrs["compress"] = bool(compress)
        f.create_dataset("/observations/qpos", data=ep["qpos"])
        f.create_dataset("/observations/qvel", data=ep["qvel"])
        f.create_dataset("/action", data=ep["action"])
        for cam in ("cam_high", "gel_left", "tactile_right"):
            frames = ep[cam]
            if compress and cam in compress:
                encoded = [cv2.imencode(compress[cam], img)[1].reshape(-1) for img in frames]
                rows = np.zeros((len(frames), max(map(len, encoded)) + 7), np.uint8)
                for i, buf in enumerate(encoded):
                    rows[i, : len(buf)] = buf
                f.create_dataset(f"/observations/images/{cam}", data=rows)
            else:
                f.create_dataset(f"/observations/images/{cam}", data=frames)
    return path


def _config(files, root, **kw) -> HDF5ImportConfig:
    dataset = ImportDatasetConfig(repo_id="test/h5_import", single_task="insert", root=root, video=False)
    return HDF5ImportConfig(files=list(files), dataset=dataset, fps=50, progress=False, **kw)


def _uint8(chw) -> np.ndarray:
    return (chw.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


def test_aloha_layout_every_value(tmp_path):
    from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations
    from lerobot_lvtg.tactile.calibration import TactileCalibration

    rng = np.random.default_rng(0)
    episodes = [_episode(rng, 7), _episode(rng, 5), _episode(rng, 6)]
    folder = tmp_path / "episodes"
    folder.mkdir()
    # Natural order: episode_2 is imported before episode_10.
    names = ["episode_2.hdf5", "episode_10.hdf5", "episode_11.hdf5"]
    for name, ep in zip(names, episodes, strict=True):
        _write_aloha(folder / name, ep)
    reference = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    calib_path = TactileCalibration.identity((W, H), reference=reference, alpha=0.8).save(tmp_path / "l.json")
    result = import_hdf5(
        _config(
            [folder],
            tmp_path / "ds",
            tactile_cameras={"gel_left": "tactile_left"},
            calibration=CalibrationPaths(tactile_left=calib_path),
            rectify=False,
        )
    )
    assert result.num_episodes == 3 and result.num_frames == 18
    assert [e["file"].split("/")[-1] for e in result.report["episodes"]] == names

    ds = LeRobotDataset("test/h5_import", root=result.root)
    assert ds.fps == 50
    assert set(ds.features) >= {HIGH, LEFT, RIGHT, OBS_STATE, ACTION}
    assert "observation.qvel" not in ds.features  # not in the default mapping
    assert ds.features[LEFT]["dtype"] == "image" and ds.features[RIGHT]["dtype"] == "image"
    row = 0
    for e, ep in enumerate(episodes):
        for t in range(len(ep["qpos"])):
            item = ds.hf_dataset[row]
            assert int(item["episode_index"]) == e and int(item["frame_index"]) == t
            assert float(item["timestamp"]) == pytest.approx(t / 50)
            np.testing.assert_array_equal(item[OBS_STATE].numpy(), ep["qpos"][t].astype(np.float32))
            np.testing.assert_array_equal(item[ACTION].numpy(), ep["action"][t].astype(np.float32))
            np.testing.assert_array_equal(_uint8(item[HIGH]), ep["cam_high"][t])
            np.testing.assert_array_equal(_uint8(item[LEFT]), ep["gel_left"][t])
            np.testing.assert_array_equal(_uint8(item[RIGHT]), ep["tactile_right"][t])
            row += 1
    stored = load_dataset_calibrations(result.root)["tactile_left"]
    np.testing.assert_array_equal(stored.reference, reference)
    assert "lvtg-import-hdf5" in (result.root / "README.md").read_text()


def test_compressed_aloha_rows(tmp_path):
    rng = np.random.default_rng(1)
    ep = _episode(rng, 4)
    path = _write_aloha(tmp_path / "episode_0.hdf5", ep, compress={"cam_high": ".jpg", "gel_left": ".png"})
    result = import_hdf5(_config([path], tmp_path / "ds", cameras=["cam_high", "gel_left"]))
    ds = LeRobotDataset("test/h5_import", root=result.root)
    gel = "observation.images.gel_left"
    with h5py.File(path) as f:
        rows = f["/observations/images/cam_high"][()]
    for t in range(4):
        item = ds.hf_dataset[t]
        # JPEG: what OpenCV decodes from the stored bytes (same channel order as written).
        np.testing.assert_array_equal(_uint8(item[HIGH]), cv2.imdecode(rows[t], cv2.IMREAD_COLOR))
        np.testing.assert_array_equal(_uint8(item[gel]), ep["gel_left"][t])  # PNG is lossless
    assert "observation.images.tactile_right" not in ds.features


def test_tactileact_layout_and_grey_images(tmp_path):
    rng = np.random.default_rng(2)
    T = 5
    pos, goal = rng.normal(size=(T, 3)), rng.normal(size=(T, 3))
    grey = rng.integers(0, 256, size=(T, H, W), dtype=np.uint8)
    with h5py.File(tmp_path / "episode_0.hdf5", "w") as f:
        f.create_dataset("/observations/position", data=pos)
        f.create_dataset("/goal_position", data=goal)
        f.create_dataset("/observations/images/wrist", data=grey)
        f.create_dataset("/observations/gelsight/depth_strain_image", data=rng.normal(size=(T, H, W, 3)))
    result = import_hdf5(_config([tmp_path / "episode_0.hdf5"], tmp_path / "ds", layout="tactileact"))
    ds = LeRobotDataset("test/h5_import", root=result.root)
    assert set(ds.meta.camera_keys) == {"observation.images.wrist"}
    for t in range(T):
        item = ds.hf_dataset[t]
        np.testing.assert_array_equal(item[OBS_STATE].numpy(), pos[t].astype(np.float32))
        np.testing.assert_array_equal(item[ACTION].numpy(), goal[t].astype(np.float32))
        np.testing.assert_array_equal(
            _uint8(item["observation.images.wrist"]), np.repeat(grey[t][..., None], 3, 2)
        )


def test_explicit_mapping_and_push(tmp_path, patched_hub):
    rng = np.random.default_rng(3)
    ep = _episode(rng, 4)
    path = _write_aloha(tmp_path / "episode_0.hdf5", ep)
    mapping = {
        "/observations/qpos": OBS_STATE,
        "/observations/qvel": "observation.velocity",
        "/action": ACTION,
        "/observations/images/gel_left": LEFT,
    }
    result = import_hdf5(_config([path], tmp_path / "ds", mapping=mapping, push_to_hub=True))
    ds = LeRobotDataset("test/h5_import", root=result.root)
    assert ds.meta.camera_keys == [LEFT]
    for t in range(4):
        np.testing.assert_array_equal(
            ds.hf_dataset[t]["observation.velocity"].numpy(), ep["qvel"][t].astype(np.float32)
        )
    assert patched_hub["upload_folder"][0]["folder_path"] == result.root
    assert "lvtg-import-hdf5" in patched_hub["card"][0]


# Bad input -------------------------------------------------------------------------------------------


def _assert_nothing_written(parent):
    assert not parent.exists() or list(parent.iterdir()) == [], list(parent.iterdir())


def test_mismatched_lengths_names_episode_and_fields(tmp_path):
    rng = np.random.default_rng(4)
    good = _write_aloha(tmp_path / "episode_0.hdf5", _episode(rng, 5))
    ep = _episode(rng, 5)
    ep["action"] = ep["action"][:4]
    bad = _write_aloha(tmp_path / "episode_1.hdf5", ep)
    with pytest.raises(
        DataImportError, match=r"episode .*episode_1.hdf5: datasets have mismatched lengths .*/action: 4"
    ):
        import_hdf5(_config([good, bad], tmp_path / "out" / "ds"))
    _assert_nothing_written(tmp_path / "out")


def test_missing_path_and_feature_drift(tmp_path):
    rng = np.random.default_rng(5)
    path = _write_aloha(tmp_path / "episode_0.hdf5", _episode(rng, 3))
    with pytest.raises(
        DataImportError,
        match=r"episode_0.hdf5: HDF5 dataset '/observations/effort' \(for observation.effort\)",
    ):
        import_hdf5(
            _config([path], tmp_path / "out" / "ds", mapping={"/observations/effort": "observation.effort"})
        )
    other = _episode(rng, 3)
    other["cam_high"] = rng.integers(0, 256, size=(3, H + 2, W, 3), dtype=np.uint8)
    drift = _write_aloha(tmp_path / "episode_1.hdf5", other)
    with pytest.raises(DataImportError, match=r"episode_1.hdf5: features differ from episode .*cam_high"):
        import_hdf5(_config([path, drift], tmp_path / "out" / "ds"))
    with h5py.File(tmp_path / "episode_2.hdf5", "w") as f:
        f.create_dataset("/observations/qpos", data=np.zeros((3, 2)))
        f.create_dataset("/action", data=np.zeros((3, 2)))
        f.create_dataset("/observations/images/depth", data=np.zeros((3, H, W), np.float32))
    with pytest.raises(
        DataImportError, match=r"image '/observations/images/depth' is float32, expected uint8"
    ):
        import_hdf5(_config([tmp_path / "episode_2.hdf5"], tmp_path / "out" / "ds"))
    _assert_nothing_written(tmp_path / "out")


def test_raw_tactile_rectified_and_usable_by_the_processor_step(tmp_path):
    """Raw finger frames are rectified with the calibration at import; the calibration stored with the
    dataset then drives TACTILE's processor step, which reproduces `TactileEnhancer` on stored frames."""
    import torch

    from lerobot_lvtg.tactile.calibration import TactileCalibration
    from lerobot_lvtg.tactile.enhance import TactileEnhancer
    from lerobot_lvtg.tactile.rectify import TactileRectifier

    rng = np.random.default_rng(6)
    raw = rng.integers(0, 256, size=(4, 24, 32, 3), dtype=np.uint8)
    with h5py.File(tmp_path / "episode_0.hdf5", "w") as f:
        f.create_dataset("/observations/qpos", data=rng.normal(size=(4, 2)))
        f.create_dataset("/action", data=rng.normal(size=(4, 2)))
        f.create_dataset("/observations/images/left_finger", data=raw)
    calib = TactileCalibration(
        camera_matrix=np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]]),
        dist_coeffs=np.array([0.05, 0.01, 0.0, 0.0]),
        image_size=(32, 24),
        roi_corners=np.array([[5.0, 4.0], [27.0, 5.0], [26.0, 20.0], [6.0, 19.0]]),
        roi_size=(16, 12),
        alpha=0.6,
        reference=rng.integers(0, 256, size=(12, 16, 3), dtype=np.uint8),
    )
    path = calib.save(tmp_path / "left.json")
    cfg = _config(
        [tmp_path / "episode_0.hdf5"],
        tmp_path / "ds",
        tactile_cameras={"left_finger": "tactile_left"},
        calibration=CalibrationPaths(tactile_left=path),
    )
    result = import_hdf5(cfg)
    ds = LeRobotDataset("test/h5_import", root=result.root)
    assert ds.features[LEFT]["shape"] == (12, 16, 3)
    rectify = TactileRectifier(calib)
    stored = np.stack([_uint8(ds.hf_dataset[t][LEFT]) for t in range(4)])
    np.testing.assert_array_equal(stored, np.stack([rectify(frame) for frame in raw]))

    step = resolve_tactile_enhancement(result.root, [LEFT], "always").step()
    batch = torch.from_numpy(stored).permute(0, 3, 1, 2).float() / 255.0
    out = step.observation({LEFT: batch})[LEFT]
    enhancer = TactileEnhancer(calib.reference, calib.alpha, calib.gain)
    expected = np.stack([enhancer(frame) for frame in stored]).transpose(0, 3, 1, 2) / 255.0
    np.testing.assert_allclose(out.numpy(), expected, atol=1.01 / 255)

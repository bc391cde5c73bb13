"""A NaN or inf in a state or an action is refused, naming the file, the dataset / topic and the first index,
before anything is written (it would become `nan` in `meta/stats.json`)."""

import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from reliability_helpers import tree_checksums

sys.path.insert(0, str(Path(__file__).parents[1] / "data_import"))
from lvtg_bag_fixtures import stream, write_bag  # noqa: E402

from lerobot_lvtg.scripts import lvtg_import_hdf5, lvtg_import_rosbag  # noqa: E402
from lerobot_lvtg.utils.values import NonFiniteValueError, first_non_finite  # noqa: E402


def test_first_non_finite_finds_the_first_bad_index():
    values = np.zeros((4, 3), np.float32)
    values[2, 1], values[3, 0] = np.inf, np.nan
    assert first_non_finite(values) == ((2, 1), float("inf"))
    assert first_non_finite(np.ones(3)) is None
    assert first_non_finite(np.array(["a"])) is None


@pytest.mark.parametrize("bad", [np.nan, -np.inf])
def test_hdf5_qpos_with_a_non_finite_value_is_refused(tmp_path, run_cli, bad):
    qpos = np.zeros((5, 3))
    qpos[3, 2] = bad
    with h5py.File(tmp_path / "episode_0.hdf5", "w") as f:
        f.create_dataset("/observations/qpos", data=qpos)
        f.create_dataset("/action", data=np.ones((5, 3)))
        f.create_dataset("/observations/images/gel", data=np.zeros((5, 6, 8, 3), np.uint8))
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(
        lvtg_import_hdf5.main, f"--files=[{tmp_path}]", "--dataset.repo_id=test/nan", "--dataset.single_task=poke",
        f"--dataset.root={tmp_path / 'ds'}", "--progress=false", "--dataset.video=false",
    )  # fmt: skip
    assert code == 2
    assert str(tmp_path / "episode_0.hdf5") in last and "'/observations/qpos'" in last and "[3, 2]" in last
    assert last.startswith("lvtg-import-hdf5: error:")
    assert tree_checksums(tmp_path) == before


def test_hdf5_action_with_nan_is_refused(tmp_path, run_cli):
    action = np.ones((5, 2))
    action[0, 0] = np.nan
    with h5py.File(tmp_path / "episode_0.hdf5", "w") as f:
        f.create_dataset("/observations/qpos", data=np.zeros((5, 2)))
        f.create_dataset("/action", data=action)
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(
        lvtg_import_hdf5.main, f"--files=[{tmp_path}]", "--dataset.repo_id=test/nan", "--dataset.single_task=poke",
        f"--dataset.root={tmp_path / 'ds'}", "--progress=false",
    )  # fmt: skip
    assert code == 2 and "'/action'" in last and "[0, 0]" in last and "nan" in last
    assert tree_checksums(tmp_path) == before


def test_rosbag_joint_state_with_nan_is_refused(tmp_path, run_cli):
    rng = np.random.default_rng(3)
    joints = stream(rng, 0.0, 0.6, 50, joints=["a", "b"])
    for msg in joints[10:]:
        msg.payload["position"] = np.array([0.5, np.nan])
    bag = write_bag(tmp_path / "c.bag", {
        "/tac": ("png", stream(rng, 0.0, 0.6, 20, image_shape=(6, 8))), "/joints": ("joints", joints),
    })  # fmt: skip
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(
        lvtg_import_rosbag.main, f"--bags=[{bag}]", "--topics.tactile_left=/tac", "--topics.state=/joints",
        "--fps=10", "--dataset.repo_id=test/nan", "--dataset.single_task=poke", f"--dataset.root={tmp_path / 'ds'}",
        "--progress=false",
    )  # fmt: skip
    assert code == 2
    assert str(bag) in last and "'/joints'" in last and "`position`" in last and "[1]" in last
    assert tree_checksums(tmp_path) == before


def test_recording_writer_refuses_a_nan_action(tmp_path):
    from lerobot_lvtg.datasets.recording import lvtg_recording_dataset_class

    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
    }
    dataset = lvtg_recording_dataset_class({}).create("test/rec", 10, features, root=tmp_path / "rec")
    good = {"observation.state": np.zeros(2, np.float32), "action": np.zeros(2, np.float32), "task": "t"}
    dataset.add_frame(good)
    with pytest.raises(NonFiniteValueError, match=r"action: non-finite value inf at index \[1\]") as info:
        dataset.add_frame({**good, "action": np.array([0.0, np.inf], np.float32)})
    assert str(tmp_path / "rec") in str(info.value) and "frame 1" in str(info.value)
    assert dataset.writer.episode_buffer["size"] == 1  # the bad frame was not added
    dataset.finalize()

"""`lvtg-import-rosbag` with a file that is not a bag, or a truncated one: one line naming the file, status 2,
nothing written."""

import sys
from pathlib import Path

import numpy as np
import pytest
from reliability_helpers import tree_checksums

sys.path.insert(0, str(Path(__file__).parents[1] / "data_import"))
from lvtg_bag_fixtures import stream, write_bag  # noqa: E402

from lerobot_lvtg.scripts.lvtg_import_rosbag import main  # noqa: E402


def _args(bag, root):
    return [f"--bags=[{bag}]", "--topics.tactile_left=/tac", "--topics.state=/joints", "--fps=10",
            "--dataset.repo_id=test/bad", "--dataset.single_task=poke", f"--dataset.root={root}",
            "--progress=false"]  # fmt: skip


def _good_bag(path):
    rng = np.random.default_rng(5)
    return write_bag(path, {
        "/tac": ("png", stream(rng, 0.0, 2.0, 20, image_shape=(6, 8))),
        "/joints": ("joints", stream(rng, 0.0, 2.0, 50, joints=["a", "b"])),
    })  # fmt: skip


@pytest.mark.parametrize(
    "content", [b"not a bag\n", b"#ROSBAG V2.0\n" + bytes(range(256)) * 4, bytes(range(256))]
)
def test_a_file_that_is_not_a_bag_is_named(tmp_path, run_cli, content):
    bag = tmp_path / "notes.bag"
    bag.write_bytes(content)
    before = tree_checksums(tmp_path)
    code, last, out = run_cli(main, *_args(bag, tmp_path / "ds"))
    assert code == 2 and last.startswith(f"lvtg-import-rosbag: error: bag {bag}: not a readable ROS bag")
    assert "Traceback" not in out
    assert tree_checksums(tmp_path) == before


@pytest.mark.parametrize("fraction", [0.3, 0.6, 0.9])
def test_a_truncated_bag_is_named(tmp_path, run_cli, fraction):
    good = _good_bag(tmp_path / "full.bag")
    bag = tmp_path / "cut.bag"
    data = good.read_bytes()
    bag.write_bytes(data[: int(len(data) * fraction)])
    good.unlink()
    before = tree_checksums(tmp_path)
    code, last, out = run_cli(main, *_args(bag, tmp_path / "ds"))
    assert code == 2 and f"bag {bag}" in last, out
    assert tree_checksums(tmp_path) == before

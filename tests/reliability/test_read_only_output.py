"""A read-only output folder is refused up front, naming the folder the user gave (not a hidden temp file),
and nothing is written.

The tests run as root in CI, where permission bits do not stop writes, so "read-only" is simulated by
`os.access` answering no for that folder (what the commands check) or, for the atomic writers, by the
temp-file creation failing with EACCES; the real permission test runs only as a normal user."""

import errno
import os
import tempfile

import h5py
import numpy as np
import pytest
from reliability_helpers import tree_checksums

from lerobot_lvtg.scripts import lvtg_convert_dataset, lvtg_import_hdf5, lvtg_sim_generate
from lerobot_lvtg.utils.errors import NotWritableError
from lerobot_lvtg.utils.io import write_json_atomic, write_png_atomic


@pytest.fixture
def locked(tmp_path, monkeypatch):
    folder = tmp_path / "locked"
    folder.mkdir()
    real_access = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode: False if str(p) == str(folder) else real_access(p, mode)
    )
    return folder


def test_import_hdf5_into_a_read_only_folder(tmp_path, locked, run_cli):
    with h5py.File(tmp_path / "episode_0.hdf5", "w") as f:
        f.create_dataset("/observations/qpos", data=np.zeros((3, 2)))
        f.create_dataset("/action", data=np.ones((3, 2)))
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(
        lvtg_import_hdf5.main, f"--files=[{tmp_path / 'episode_0.hdf5'}]", "--dataset.repo_id=test/ro",
        "--dataset.single_task=poke", f"--dataset.root={locked / 'ds'}", "--progress=false",
    )  # fmt: skip
    assert code == 2
    assert (
        last
        == f"lvtg-import-hdf5: error: `dataset.root`: cannot create {locked / 'ds'}: folder {locked} is not writable"
    )
    assert ".partial" not in last and tree_checksums(tmp_path) == before


def test_sim_generate_into_a_read_only_folder(tmp_path, locked, run_cli):
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(
        lvtg_sim_generate.main, f"--dataset.root={locked / 'ds'}", "--dataset.num_episodes=1"
    )
    assert code == 2 and str(locked) in last and "not writable" in last and ".tmp" not in last
    assert tree_checksums(tmp_path) == before


def test_convert_into_a_read_only_folder(tmp_path, locked, run_cli):
    from lerobot_lvtg.datasets.synthetic import SyntheticLVTGSpec, build_synthetic_dataset

    src = build_synthetic_dataset(tmp_path / "src", SyntheticLVTGSpec(num_episodes=1, episode_length=4))
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(
        lvtg_convert_dataset.main, "--dataset.repo_id=local/src", f"--dataset.root={src.root}",
        f"--new_root={locked / 'out'}", name="lvtg-convert-dataset",
    )  # fmt: skip
    assert code == 2 and "`new_root`" in last and str(locked) in last
    assert tree_checksums(tmp_path) == before


def test_atomic_writers_name_the_folder_not_the_temp_file(tmp_path, monkeypatch):
    def denied(*args, dir=None, prefix="", suffix="", **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", os.path.join(dir, f"{prefix}abc{suffix}"))

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(NotWritableError) as info:
        write_png_atomic(tmp_path / "sheet.png", np.zeros((2, 2, 3), np.uint8))
    assert (
        str(info.value)
        == f"cannot write {tmp_path / 'sheet.png'}: folder {tmp_path} is not writable (Permission denied)"
    )
    with pytest.raises(NotWritableError, match="summary.json"):
        write_json_atomic(tmp_path / "summary.json", {})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permission bits")
def test_real_read_only_folder(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(NotWritableError, match=f"folder {folder} is not writable"):
            write_png_atomic(folder / "x.png", np.zeros((2, 2, 3), np.uint8))
    finally:
        folder.chmod(0o755)

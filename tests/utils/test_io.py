"""The atomic writers: exact JSON layout, NaN as null, failures keep the old file, lossless PNG, staged folders."""

import json
import math
import os
import stat

import numpy as np
import pytest
from PIL import Image

import lerobot_lvtg.utils.io as lvtg_io
from lerobot_lvtg.utils.io import (
    StagedDir,
    write_bytes_atomic,
    write_json_atomic,
    write_png_atomic,
    write_text_atomic,
)


def _no_constants(token: str):
    raise AssertionError(f"invalid JSON token {token!r} in the file")


def test_json_layout_keeps_innermost_number_lists_on_one_line(tmp_path):
    content = {
        "camera_matrix": [[90.0, 0.0, 79.5], [0, 91, -6e-05], [0, 0, 1]],
        "nested": {"roi_size": [64, 48], "names": ["a", "b"]},
        "empty": [],
        "text": "kept as is: [1,  2] [ 3 ]\n",
        "flag": True,
    }
    path = tmp_path / "sub" / "cal.json"  # the parent folder is created
    write_json_atomic(path, content)
    expected = (
        "{\n"
        '  "camera_matrix": [\n'
        "    [90.0, 0.0, 79.5],\n"
        "    [0, 91, -6e-05],\n"
        "    [0, 0, 1]\n"
        "  ],\n"
        '  "nested": {\n'
        '    "roi_size": [64, 48],\n'
        '    "names": [\n'
        '      "a",\n'
        '      "b"\n'
        "    ]\n"
        "  },\n"
        '  "empty": [],\n'
        '  "text": "kept as is: [1,  2] [ 3 ]\\n",\n'
        '  "flag": true\n'
        "}\n"
    )
    assert path.read_text() == expected
    assert json.loads(path.read_text()) == content


def test_non_finite_floats_are_written_as_null(tmp_path):
    nan, inf = float("nan"), float("inf")
    content = {
        "mean": nan,
        "row": [1.5, inf, -inf],
        "matrix": [[np.float64(nan), 2.0]],
        "from_default": np.float32(nan),  # not a float: converted by `default`, then nulled
        "finite": 0.25,
    }
    path = tmp_path / "results.json"
    write_json_atomic(path, content, default=float)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert '"row": [1.5, null, null]' in text and "[null, 2.0]" in text
    assert json.loads(text, parse_constant=_no_constants) == {
        "mean": None,
        "row": [1.5, None, None],
        "matrix": [[None, 2.0]],
        "from_default": None,
        "finite": 0.25,
    }
    assert math.isnan(content["mean"])  # the caller's object is not modified


def _raise(_obj):
    raise ValueError("no conversion for this value")


@pytest.mark.parametrize(
    "content, default, error",
    [
        ({"x": object()}, None, TypeError),  # not serialisable
        ({"x": object()}, _raise, ValueError),  # the converter raises
    ],
)
def test_a_failed_json_write_keeps_the_previous_file(tmp_path, content, default, error):
    path = tmp_path / "out.json"
    write_json_atomic(path, {"version": 1})
    before = path.read_bytes()
    with pytest.raises(error):
        write_json_atomic(path, content, default=default)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["out.json"], "no temporary file may be left behind"


def test_a_failure_after_the_temp_file_exists_removes_it(tmp_path, monkeypatch):
    path = tmp_path / "out.json"
    write_json_atomic(path, {"version": 1})
    before = path.read_bytes()

    def full_disk(_fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(lvtg_io.os, "fsync", full_disk)  # fails between the write and the rename
    with pytest.raises(OSError, match="No space left"):
        write_json_atomic(path, {"version": 2})
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["out.json"], "no temporary file may be left behind"


def test_text_and_bytes_are_written_exactly_with_the_usual_file_mode(tmp_path):
    text_path, bytes_path = tmp_path / "a" / "table.md", tmp_path / "blob.bin"
    write_text_atomic(text_path, "| task | ± |\n")
    write_bytes_atomic(bytes_path, b"\x00\xff")
    assert text_path.read_bytes() == "| task | ± |\n".encode()
    assert bytes_path.read_bytes() == b"\x00\xff"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(text_path.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0600
    with pytest.raises(TypeError, match="table.md"):
        write_text_atomic(text_path, b"bytes")


def test_png_round_trip_is_bit_exact(tmp_path):
    image = np.random.default_rng(0).integers(0, 256, size=(17, 23, 3), dtype=np.uint8)
    path = tmp_path / "ref.png"
    write_png_atomic(path, image[:, ::-1])  # a non-contiguous view is fine
    np.testing.assert_array_equal(np.asarray(Image.open(path).convert("RGB")), image[:, ::-1])
    assert os.listdir(tmp_path) == ["ref.png"]


def test_staged_dir_appears_only_when_committed_and_leaves_nothing_behind(tmp_path):
    dest = tmp_path / "out"
    with StagedDir(dest) as stage:
        (stage.path / "a.txt").write_text("new")
        assert not dest.exists()  # nothing at the destination until the commit
        stage.commit()
    assert (dest / "a.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_staged_dir_failure_keeps_the_old_folder_and_removes_the_staging(tmp_path):
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "old.txt").write_text("old")
    with pytest.raises(RuntimeError, match="boom"), StagedDir(dest, replace=True) as stage:
        (stage.path / "half.txt").write_text("half")
        raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in dest.iterdir()) == ["old.txt"]


def test_staged_dir_replaces_only_with_replace_and_commits_an_inner_folder(tmp_path):
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "old.txt").write_text("old")
    with StagedDir(dest) as stage:
        (stage.path / "x").write_text("x")
        with pytest.raises(FileExistsError, match=str(dest)):
            stage.commit()
    assert sorted(p.name for p in dest.iterdir()) == ["old.txt"]
    with StagedDir(dest, replace=True) as stage:
        built = stage.path / "dataset"
        built.mkdir()
        (built / "new.txt").write_text("new")
        (stage.path / "scratch.txt").write_text("scratch")  # beside the committed folder: removed
        stage.commit(built)
    assert sorted(p.name for p in dest.iterdir()) == ["new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_staged_dir_without_create_leaves_the_folder_to_the_caller(tmp_path):
    stage = StagedDir(tmp_path / "sub" / "out", create=False)
    assert not stage.path.exists() and stage.path.parent == tmp_path / "sub"
    assert stage.path.name == f".out.tmp-{os.getpid()}"  # what remove_stale_temp_dirs recognises

"""Image decoding and resampling units, against direct computations; and the import CLIs."""

import sys
import types

import cv2
import numpy as np
import pytest
from lvtg_bag_fixtures import stream, write_bag

from lerobot_lvtg.data_import.decode import decode_compressed_image, decode_raw_image
from lerobot_lvtg.data_import.errors import DataImportError
from lerobot_lvtg.data_import.resample import sync_streams

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)


def _raw(encoding: str, pixels: np.ndarray, pad: int = 0):
    h, w = pixels.shape[:2]
    rows = pixels.reshape(h, -1)
    rows = np.concatenate([rows, np.full((h, pad), 99, np.uint8)], axis=1)
    return types.SimpleNamespace(
        encoding=encoding, height=h, width=w, step=rows.shape[1], data=rows.reshape(-1)
    )


@pytest.mark.parametrize(
    ("encoding", "stored", "expected"),
    [
        ("rgb8", RGB, RGB),
        ("bgr8", RGB[..., ::-1], RGB),
        ("rgba8", np.dstack([RGB, np.full((5, 7), 7, np.uint8)]), RGB),
        ("bgra8", np.dstack([RGB[..., ::-1], np.zeros((5, 7), np.uint8)]), RGB),
        ("mono8", RGB[..., 1], np.repeat(RGB[..., 1:2], 3, axis=2)),
    ],
    ids=["rgb8", "bgr8", "rgba8", "bgra8", "mono8"],
)
def test_raw_encodings_with_row_padding(encoding, stored, expected):
    out = decode_raw_image(_raw(encoding, np.ascontiguousarray(stored), pad=3), "here")
    np.testing.assert_array_equal(out, expected)


def test_raw_errors_name_topic_and_encoding():
    with pytest.raises(DataImportError, match=r"/cam: unknown image encoding 'bayer_rggb8'.*rgb8"):
        decode_raw_image(_raw("bayer_rggb8", RGB), "/cam")
    short = _raw("rgb8", RGB)
    short.data = short.data[:-1]
    with pytest.raises(DataImportError, match=r"/cam: image data of 104 bytes does not fit"):
        decode_raw_image(short, "/cam")


def _compressed(fmt: str, array: np.ndarray, ext: str):
    return types.SimpleNamespace(format=fmt, data=cv2.imencode(ext, array)[1].reshape(-1))


def test_compressed_formats():
    bgr = np.ascontiguousarray(RGB[..., ::-1])
    jpeg = _compressed("rgb8; jpeg compressed bgr8", bgr, ".jpg")
    np.testing.assert_array_equal(
        decode_compressed_image(jpeg, "x"), cv2.imdecode(jpeg.data, cv2.IMREAD_COLOR)[..., ::-1]
    )
    np.testing.assert_array_equal(decode_compressed_image(_compressed("png", bgr, ".png"), "x"), RGB)
    # image_transport with an rgb8 target writes the RGB array as it is.
    np.testing.assert_array_equal(
        decode_compressed_image(_compressed("rgb8; png compressed rgb8", RGB, ".png"), "x"), RGB
    )
    mono = decode_compressed_image(
        _compressed("mono8; png compressed mono8", RGB[..., 0].copy(), ".png"), "x"
    )
    np.testing.assert_array_equal(mono, np.repeat(RGB[..., :1], 3, axis=2))
    with pytest.raises(DataImportError, match=r"/tac: unknown CompressedImage format 'h264'"):
        decode_compressed_image(types.SimpleNamespace(format="h264", data=np.zeros(4, np.uint8)), "/tac")
    with pytest.raises(DataImportError, match="unknown CompressedImage format '16UC1; compressedDepth png'"):
        decode_compressed_image(types.SimpleNamespace(format="16UC1; compressedDepth png", data=b""), "/d")
    with pytest.raises(DataImportError, match=r"/tac: the image bytes could not be decoded"):
        decode_compressed_image(
            types.SimpleNamespace(format="jpeg", data=np.arange(50, dtype=np.uint8)), "/tac"
        )


def test_sync_rules():
    s = 1_000_000_000
    # Grid at 10 fps from 1.0 s; "b" has a message exactly halfway (tie -> older) and a long gap.
    stamps = {
        "a": np.arange(10, 21) * s // 10,
        "b": np.array([10, 14, 16, 20]) * s // 10 + np.array([0, 5, 0, 0]) * s // 100,
    }
    nearest = sync_streams(stamps, fps=10, mode="nearest", tolerance_s=0.06)
    older = sync_streams(stamps, fps=10, mode="nearest_older", tolerance_s=0.06)
    np.testing.assert_array_equal(nearest.grid_ns, np.arange(10, 21) * s // 10)
    # b stamps: 1.0, 1.45, 1.6, 2.0 -> grid 1.5 is 0.05 from 1.45 and 0.1 from 1.6.
    assert nearest.streams["b"].indices.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3]
    assert older.streams["b"].indices.tolist() == [0, 0, 0, 0, 0, 1, 2, 2, 2, 2, 3]
    assert (older.streams["b"].offsets_s >= 0).all()
    # |offsets| of b: 0, .1, .2, .15, .05, .05, 0, .1, .2 (tie at 1.8 s -> the older 1.6 s), .1, 0
    assert nearest.accepted.tolist() == [
        True,
        False,
        False,
        False,
        True,
        True,
        True,
        False,
        False,
        False,
        True,
    ]
    assert nearest.segments() == [(0, 1), (4, 7), (10, 11)]
    assert nearest.segments(min_length=2) == [(4, 7)]
    assert nearest.max_accepted_offset_s("b") == pytest.approx(0.05)
    assert sync_streams(stamps, fps=10).tolerance_s == pytest.approx(0.1)  # default: one frame period
    with pytest.raises(
        DataImportError,
        match=r"no overlap in time between the streams \(a: 1.000..2.000 s; late: 3.000..3.000 s\)",
    ):
        sync_streams({"a": stamps["a"], "late": np.array([3 * s])}, fps=10)
    with pytest.raises(DataImportError, match="topic '/x' has no messages"):
        sync_streams({"x": np.array([], np.int64)}, fps=10, labels={"x": "topic '/x'"})
    with pytest.raises(DataImportError, match="`sync` must be one of"):
        sync_streams(stamps, fps=10, mode="linear")


def test_rosbag_cli(tmp_path, monkeypatch, capsys):
    from lerobot_lvtg.scripts import lvtg_import_rosbag

    rng = np.random.default_rng(1)
    scene = {
        "/tac": ("png", stream(rng, 0.0, 0.6, 20, jitter_s=0.002, image_shape=(6, 8))),
        "/joints": ("joints", stream(rng, 0.0, 0.6, 50, joints=["a", "b"])),
    }
    bag = write_bag(tmp_path / "c.bag", scene)
    base = [
        "lvtg-import-rosbag",
        f"--bags=[{bag}]",
        "--topics.tactile_left=/tac",
        "--topics.state=/joints",
        "--fps=10",
        "--dataset.repo_id=test/cli",
        "--dataset.single_task=poke",
        "--progress=false",
    ]
    monkeypatch.setattr(sys, "argv", base + [f"--dataset.root={tmp_path / 'ds'}"])
    lvtg_import_rosbag.main()
    printed = capsys.readouterr().out
    assert "observation.images.tactile_left" in printed and "max offset" in printed
    assert (tmp_path / "ds" / "meta" / "info.json").is_file()

    monkeypatch.setattr(sys, "argv", base + ["--topics.action=/nope", f"--dataset.root={tmp_path / 'ds2'}"])
    with pytest.raises(SystemExit) as exit_info:
        lvtg_import_rosbag.main()
    assert exit_info.value.code == 2
    assert "topic '/nope' (action) not found" in capsys.readouterr().err
    assert not (tmp_path / "ds2").exists()


def test_hdf5_cli(tmp_path, monkeypatch, capsys):
    import h5py

    from lerobot_lvtg.scripts import lvtg_import_hdf5

    with h5py.File(tmp_path / "episode_0.hdf5", "w") as f:
        f.create_dataset("/observations/qpos", data=np.zeros((3, 2)))
        f.create_dataset("/action", data=np.ones((3, 2)))
        f.create_dataset("/observations/images/gel", data=np.zeros((3, 6, 8, 3), np.uint8))
    argv = [
        "lvtg-import-hdf5",
        f"--files=[{tmp_path}]",
        "--tactile_cameras={gel: tactile_right}",
        "--dataset.repo_id=test/cli_h5",
        "--dataset.single_task=poke",
        f"--dataset.root={tmp_path / 'ds'}",
        "--progress=false",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    lvtg_import_hdf5.main()
    assert "1 episodes, 3 frames" in capsys.readouterr().out
    info = (tmp_path / "ds" / "meta" / "info.json").read_text()
    assert "observation.images.tactile_right" in info

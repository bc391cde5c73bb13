"""`lvtg-convert-dataset`: enhanced tactile frames, lossless, everything else unchanged."""

import json
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_lvtg.datasets.convert import convert_dataset
from lerobot_lvtg.datasets.synthetic import (
    FRONT_KEY,
    TACTILE_LEFT_KEY,
    TACTILE_RIGHT_KEY,
    SyntheticLVTGSpec,
    build_synthetic_dataset,
    generate_episode,
    tactile_reference,
)
from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations, load_dataset_representations
from lerobot_lvtg.datasets.tactile_enhancement import resolve_tactile_enhancement
from lerobot_lvtg.scripts import lvtg_convert_dataset
from lerobot_lvtg.tactile.calibration import CalibrationError
from lerobot_lvtg.tactile.enhance import TactileEnhancer

SPEC = SyntheticLVTGSpec(num_episodes=2, episode_length=12, seed=3)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    return build_synthetic_dataset(tmp_path_factory.mktemp("convert") / "src", SPEC).root


def _uint8(item, key):
    return (item[key].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


def test_cli_converts_losslessly_and_copies_the_rest(source, tmp_path, monkeypatch):
    out = tmp_path / "enhanced"
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "lvtg-convert-dataset",
            "--dataset.repo_id=local/src",
            f"--dataset.root={source}",
            f"--new_root={out}",
        ],
    )
    assert lvtg_convert_dataset.main() == 0

    converted = LeRobotDataset("local/enhanced", root=out)
    assert converted.num_frames == SPEC.num_episodes * SPEC.episode_length
    calibrations = load_dataset_calibrations(source)
    enhancers = {
        key: TactileEnhancer(calibrations[name].reference, calibrations[name].alpha, calibrations[name].gain)
        for key, name in ((TACTILE_LEFT_KEY, "tactile_left"), (TACTILE_RIGHT_KEY, "tactile_right"))
    }
    episode = generate_episode(SPEC, 1)
    for t in (0, SPEC.episode_length - 1):
        item = converted[SPEC.episode_length + t]
        for key, enhancer in enhancers.items():
            # Bit-exact: the stored PNG is the NumPy enhancement of the original frame.
            np.testing.assert_array_equal(_uint8(item, key), enhancer(episode[key][t]))
        np.testing.assert_allclose(item["observation.state"].numpy(), episode["observation.state"][t])
    # The press of the last frames shows up in the dark channel.
    last = converted[2 * SPEC.episode_length - 1]
    assert _uint8(last, TACTILE_LEFT_KEY)[..., 0].max() > 30

    # Everything else is unchanged: videos byte for byte, non-tactile columns equal.
    video = next((source / "videos").rglob("*.mp4")).relative_to(source)
    assert (out / video).read_bytes() == (source / video).read_bytes()
    src_table = pq.read_table(next((source / "data").rglob("*.parquet")))
    out_table = pq.read_table(next((out / "data").rglob("*.parquet")))
    for name in src_table.schema.names:
        if name not in (TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY):
            assert src_table.column(name).equals(out_table.column(name)), name
    assert (out / "meta/tasks.parquet").read_bytes() == (source / "meta/tasks.parquet").read_bytes()

    # Stats of the tactile keys were recomputed (the blue channel is now the corrected reference).
    stats = json.loads((out / "meta/stats.json").read_text())
    src_stats = json.loads((source / "meta/stats.json").read_text())
    assert stats[FRONT_KEY] == src_stats[FRONT_KEY]
    frames = np.stack(
        [
            enhancers[TACTILE_LEFT_KEY](f)
            for e in range(2)
            for f in generate_episode(SPEC, e)[TACTILE_LEFT_KEY]
        ]
    )
    np.testing.assert_allclose(
        np.array(stats[TACTILE_LEFT_KEY]["max"]).ravel(), frames.max(axis=(0, 1, 2)) / 255, atol=1e-6
    )
    assert load_dataset_representations(out) == {"tactile_left": "enhanced", "tactile_right": "enhanced"}
    assert not list(tmp_path.glob(".enhanced.tmp-*"))


def test_converted_equals_processor_step_output(source, tmp_path):
    """Offline conversion and the online processor step give the same images."""
    out = convert_dataset(source, tmp_path / "enh", show_progress=False)
    step = resolve_tactile_enhancement(source, [TACTILE_LEFT_KEY], "always").step()
    original = LeRobotDataset("local/src", root=source)[5]
    converted = LeRobotDataset("local/enh", root=out)[5]
    online = step.enhance_tensor(TACTILE_LEFT_KEY, original[TACTILE_LEFT_KEY][None])[0]
    assert (online - converted[TACTILE_LEFT_KEY]).abs().max() * 255 <= 1.0 + 1e-4


def test_refuses_double_enhancement_and_bad_inputs(source, tmp_path):
    out = convert_dataset(source, tmp_path / "once", show_progress=False)
    with pytest.raises(CalibrationError, match="already enhanced"):
        convert_dataset(out, tmp_path / "twice", show_progress=False)
    # The policy and the encoder read converted frames as they are: never enhanced a second time.
    again = resolve_tactile_enhancement(out, [TACTILE_LEFT_KEY], "always")
    assert again.step() is None and again.already_enhanced == [TACTILE_LEFT_KEY]
    assert again.representation == "enhanced"
    with pytest.raises(FileExistsError):
        convert_dataset(source, out, show_progress=False)
    with pytest.raises(CalibrationError, match="image_size"):
        convert_dataset(
            source,
            tmp_path / "raw",
            input_kind="raw",
            calibrations={
                "tactile_left": load_dataset_calibrations(source)["tactile_left"].replace(
                    image_size=(128, 96),
                    roi_corners=[[0, 0], [63, 0], [63, 47], [0, 47]],
                    camera_matrix=[[128, 0, 63.5], [0, 128, 47.5], [0, 0, 1]],
                )
            },
        )
    with pytest.raises(CalibrationError, match="tactile_middle"):
        convert_dataset(
            source,
            tmp_path / "x",
            calibrations={"tactile_middle": load_dataset_calibrations(source)["tactile_left"]},
        )
    with pytest.raises(CalibrationError, match="roi_size"):
        convert_dataset(
            source, tmp_path / "y", calibrations={"front": load_dataset_calibrations(source)["tactile_left"]}
        )
    assert not list(tmp_path.glob(".*partial*")), "failed conversions leave no temporary folder"


def test_video_stored_tactile_becomes_lossless_images(source, tmp_path):
    """Tactile recorded as video: decoded by LeRobot, enhanced, stored as PNG; its videos are dropped."""
    from lerobot_lvtg.datasets.synthetic import synthetic_features

    features = synthetic_features(SPEC)
    features[TACTILE_LEFT_KEY] = {**features[TACTILE_LEFT_KEY], "dtype": "video"}
    ds = LeRobotDataset.create(repo_id="local/vid", fps=SPEC.fps, features=features, root=tmp_path / "vid")
    episode = generate_episode(SPEC, 0)
    for t in range(SPEC.episode_length):
        ds.add_frame({**{k: episode[k][t] for k in features}, "task": "grasp"})
    ds.save_episode()
    ds.finalize()
    cals = {"tactile_left": load_dataset_calibrations(source)["tactile_left"]}
    out = convert_dataset(ds.root, tmp_path / "enh", cals, show_progress=False)

    converted = LeRobotDataset("local/enh", root=out)
    assert converted.meta.features[TACTILE_LEFT_KEY]["dtype"] == "image"
    assert not (out / "videos" / TACTILE_LEFT_KEY).exists() and (out / "videos" / FRONT_KEY).is_dir()
    original = LeRobotDataset("local/vid", root=ds.root)
    cal = cals["tactile_left"]
    enhancer = TactileEnhancer(cal.reference, cal.alpha, cal.gain)
    for i in (0, SPEC.episode_length - 1):
        decoded = _uint8(original[i], TACTILE_LEFT_KEY)  # what the (lossy) video holds
        np.testing.assert_array_equal(_uint8(converted[i], TACTILE_LEFT_KEY), enhancer(decoded))
    episodes = pq.read_table(next((out / "meta/episodes").rglob("*.parquet"))).schema.names
    assert not [n for n in episodes if n.startswith(f"videos/{TACTILE_LEFT_KEY}/")]
    assert [n for n in episodes if n.startswith(f"videos/{FRONT_KEY}/")]


def test_raw_frames_are_rectified_first(tmp_path):
    """A dataset of raw (larger, offset) frames: conversion rectifies with the calibration, then enhances."""
    from lerobot_lvtg.tactile.calibration import TactileCalibration

    reference = tactile_reference(SPEC, 0)
    h, w = SPEC.tactile_size
    raw_w, raw_h = w + 20, h + 10
    features = {
        TACTILE_LEFT_KEY: {
            "dtype": "image",
            "shape": (raw_h, raw_w, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (7,), "names": None},
    }
    ds = LeRobotDataset.create(
        repo_id="local/raw", fps=10, features=features, root=tmp_path / "raw", use_videos=False
    )
    frames = generate_episode(SPEC, 1)[TACTILE_LEFT_KEY]
    for f in frames:
        canvas = np.zeros((raw_h, raw_w, 3), np.uint8)
        canvas[4 : 4 + h, 12 : 12 + w] = f  # the gel sits at (12, 4) in the raw frame
        ds.add_frame({TACTILE_LEFT_KEY: canvas, "observation.state": np.zeros(7, np.float32), "task": "t"})
    ds.save_episode()
    ds.finalize()
    cal = TactileCalibration(
        camera_matrix=[[100.0, 0, raw_w / 2], [0, 100.0, raw_h / 2], [0, 0, 1]],
        dist_coeffs=np.zeros(4),
        image_size=(raw_w, raw_h),
        roi_corners=[[12, 4], [12 + w - 1, 4], [12 + w - 1, 4 + h - 1], [12, 4 + h - 1]],
        roi_size=(w, h),
        alpha=0.8,
        reference=reference,
        distortion_model="none",
    )
    out = convert_dataset(
        ds.root, tmp_path / "enh", {"tactile_left": cal}, input_kind="raw", show_progress=False
    )
    converted = LeRobotDataset("local/enh", root=out)
    assert tuple(converted.meta.features[TACTILE_LEFT_KEY]["shape"]) == (h, w, 3)
    enhancer = TactileEnhancer(reference, 0.8, cal.gain)
    np.testing.assert_array_equal(_uint8(converted[len(frames) - 1], TACTILE_LEFT_KEY), enhancer(frames[-1]))

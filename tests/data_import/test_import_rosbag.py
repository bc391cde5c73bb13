"""ROS bag import: real bags written with rosbags' writer, imported, and compared with a brute-force
resampling reference computed here from the messages that were written."""

from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE
from lvtg_bag_fixtures import NS, expected_choice, stream, write_bag

from lerobot_lvtg.data_import.errors import DataImportError
from lerobot_lvtg.data_import.rosbag import RosbagImportConfig, TopicsConfig, import_rosbags
from lerobot_lvtg.data_import.writer import CalibrationPaths, ImportDatasetConfig

FRONT = "observation.images.front"
LEFT = "observation.images.tactile_left"
RIGHT = "observation.images.tactile_right"
JOINTS = ["j1", "j2", "j3"]
IMG = (6, 8)  # (H, W): tiny, but larger than 3 so LeRobot's CHW checks hold


def _topics() -> TopicsConfig:
    return TopicsConfig(
        rgb="/cam/color",
        tactile_left="/lvtg/left",
        tactile_right="/lvtg/right",
        state="/joints",
        action="/cmd",
    )


def _config(bags, root, **kw) -> RosbagImportConfig:
    dataset = ImportDatasetConfig(
        repo_id="test/bag_import", single_task="grasp", root=root, video=kw.pop("video", False)
    )
    return RosbagImportConfig(
        bags=list(bags), topics=kw.pop("topics", _topics()), dataset=dataset, progress=False, **kw
    )


def _scene(seed: int = 0, drop=(0.70, 1.05)):
    """Five streams at different rates with jitter; the left finger drops frames in `drop`."""
    rng = np.random.default_rng(seed)
    cmd = stream(rng, 0.0, 1.6, 25, jitter_s=0.002, joints=JOINTS[::-1])  # names in another order
    return {
        "/cam/color": ("bgr8", stream(rng, 0.00, 1.60, 15, jitter_s=0.003, image_shape=IMG)),
        "/lvtg/left": ("rgb8", stream(rng, 0.05, 1.60, 20, jitter_s=0.002, drop=drop, image_shape=IMG)),
        "/lvtg/right": ("png", stream(rng, 0.02, 1.55, 20, jitter_s=0.002, image_shape=IMG)),
        "/joints": ("joints", stream(rng, 0.00, 1.60, 50, jitter_s=0.001, joints=JOINTS)),
        "/cmd": ("joints", cmd),
    }


def _reference(scene, fps, mode, tolerance_s):
    """Grid, chosen message per stream and frame, offsets and accepted frames, by brute force."""
    stamps = {topic: [m.stamp_ns for m in msgs] for topic, (_, msgs) in scene.items()}
    start = max(min(s) for s in stamps.values())
    stop = min(max(s) for s in stamps.values())
    grid = []
    k = 0
    while start + round(k * NS / fps) <= stop:
        grid.append(start + round(k * NS / fps))
        k += 1
    chosen = {t: [expected_choice(s, g, mode) for g in grid] for t, s in stamps.items()}
    offsets = {
        t: np.array([(g - stamps[t][i]) / NS for g, i in zip(grid, chosen[t], strict=True)]) for t in stamps
    }
    accepted = np.all([np.abs(o) <= tolerance_s for o in offsets.values()], axis=0)
    return grid, chosen, offsets, accepted


def _runs(mask):
    runs, start = [], None
    for i, ok in enumerate(list(mask) + [False]):
        if ok and start is None:
            start = i
        if not ok and start is not None:
            runs.append((start, i))
            start = None
    return runs


def _uint8(chw) -> np.ndarray:
    return (chw.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


@pytest.mark.parametrize("mode", ["nearest", "nearest_older"])
def test_import_matches_bruteforce_resampling(tmp_path, mode):
    scene = _scene()
    bag = write_bag(tmp_path / "run.bag", scene)
    fps, tol = 10, 0.08 if mode == "nearest" else 0.12
    result = import_rosbags(_config([bag], tmp_path / "out" / "ds", fps=fps, sync=mode, tolerance_s=tol))

    grid, chosen, offsets, accepted = _reference(scene, fps, mode, tol)
    runs = _runs(accepted)
    assert len(runs) >= 2, "the dropped-frame gap must split the bag"
    assert result.num_episodes == len(runs)
    assert result.num_frames == int(accepted.sum())
    assert not accepted.all()

    report = result.report["bags"][0]
    assert report["segments"] == [list(r) for r in runs]
    assert report["grid_frames"] == len(grid)
    keys = {
        "/cam/color": FRONT,
        "/lvtg/left": LEFT,
        "/lvtg/right": RIGHT,
        "/joints": OBS_STATE,
        "/cmd": ACTION,
    }
    for topic, key in keys.items():
        expected_max = float(np.abs(offsets[topic][accepted]).max())
        assert report["streams"][key]["max_offset_s"] == pytest.approx(expected_max, abs=1e-9)
        assert report["streams"][key]["timestamp_source"] == "header"
        refused = int((np.abs(offsets[topic]) > tol).sum())
        assert report["streams"][key]["frames_refused"] == refused
    # The gap is the left finger's: only it refuses frames.
    assert report["streams"][LEFT]["frames_refused"] > 0
    if mode == "nearest_older":
        assert all((offsets[t][accepted] >= 0).all() for t in offsets)

    ds = LeRobotDataset("test/bag_import", root=result.root)
    assert ds.num_episodes == len(runs)
    frames = [k for a, b in runs for k in range(a, b)]
    for episode, (a, b) in zip(result.report["episodes"], runs, strict=True):
        assert episode["grid_frames"] == [a, b]
        for topic, key in keys.items():
            msgs = scene[topic][1]
            assert episode["source_stamps_ns"][key] == [msgs[chosen[topic][k]].stamp_ns for k in range(a, b)]
    hf = ds.hf_dataset
    for row, k in enumerate(frames):
        item = hf[row]
        for topic, key in ((t, keys[t]) for t in ("/cam/color", "/lvtg/left", "/lvtg/right")):
            expected = scene[topic][1][chosen[topic][k]].payload["rgb"]
            np.testing.assert_array_equal(_uint8(item[key]), expected, err_msg=f"{key} frame {k}")
        state = scene["/joints"][1][chosen["/joints"][k]].payload["position"]
        np.testing.assert_allclose(item[OBS_STATE].numpy(), state.astype(np.float32), rtol=0, atol=0)
        # No `action_joints`: the action keeps the first message's joint order (j3, j2, j1), as written.
        cmd = scene["/cmd"][1][chosen["/cmd"][k]].payload["position"]
        np.testing.assert_allclose(item[ACTION].numpy(), cmd.astype(np.float32), rtol=0, atol=0)
    assert ds.features[OBS_STATE]["names"] == JOINTS
    assert ds.features[ACTION]["names"] == JOINTS[::-1]  # all joints of the first message, in its order
    assert ds.features[LEFT]["dtype"] == "image" and ds.features[RIGHT]["dtype"] == "image"
    assert (result.root / "README.md").read_text().count("lvtg-import-rosbag") >= 1


def test_action_joints_reorder_and_receive_time(tmp_path):
    scene = {k: v for k, v in _scene(seed=1).items() if k in ("/joints", "/cmd")}
    bag = write_bag(tmp_path / "j.bag", scene)
    topics = TopicsConfig(state="/joints", action="/cmd")
    result = import_rosbags(
        _config([bag], tmp_path / "ds", topics=topics, fps=20, action_joints=JOINTS, timestamps="receive")
    )
    ds = LeRobotDataset("test/bag_import", root=result.root)
    assert ds.features[ACTION]["names"] == JOINTS
    episode = result.report["episodes"][0]
    receive = {m.receive_ns: m for m in scene["/cmd"][1]}
    for row, stamp in enumerate(episode["source_stamps_ns"][ACTION]):
        assert stamp in receive  # receive times, not header stamps
        expected = receive[stamp].payload["position"][::-1].astype(np.float32)  # reordered to j1, j2, j3
        np.testing.assert_array_equal(ds.hf_dataset[row][ACTION].numpy(), expected)
    assert result.report["bags"][0]["streams"][ACTION]["timestamp_source"] == "receive"


def test_ros2_bag_and_calibrated_tactile(tmp_path):
    from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations
    from lerobot_lvtg.tactile.calibration import TactileCalibration
    from lerobot_lvtg.tactile.rectify import TactileRectifier

    rng = np.random.default_rng(3)
    raw_hw = (24, 32)
    scene = {
        "/lvtg/left": ("rgb8", stream(rng, 0.0, 0.5, 20, image_shape=raw_hw)),
        "/joints": ("joints", stream(rng, 0.0, 0.5, 40, joints=JOINTS)),
    }
    bag = write_bag(tmp_path / "ros2_bag", scene, ros2=True)
    calib = TactileCalibration(
        camera_matrix=np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]]),
        dist_coeffs=np.array([0.05, 0.0, 0.0, 0.0]),
        image_size=(32, 24),
        roi_corners=np.array([[6.0, 4.0], [26.0, 5.0], [25.0, 19.0], [7.0, 18.0]]),
        roi_size=(16, 12),
        alpha=0.5,
        reference=rng.integers(0, 256, size=(12, 16, 3), dtype=np.uint8),
    )
    calib_path = calib.save(tmp_path / "left.json")
    # The same topic also feeds an extra RGB camera, unrectified.
    topics = TopicsConfig(tactile_left="/lvtg/left", state="/joints", cameras={"wrist": "/lvtg/left"})
    cfg = _config(
        [bag], tmp_path / "ds", topics=topics, fps=10, calibration=CalibrationPaths(tactile_left=calib_path)
    )
    result = import_rosbags(cfg)

    rectify = TactileRectifier(TactileCalibration.load(calib_path))
    ds = LeRobotDataset("test/bag_import", root=result.root)
    assert ds.features[LEFT]["shape"] == (12, 16, 3)
    stamps = {m.stamp_ns: m for m in scene["/lvtg/left"][1]}
    for row, stamp in enumerate(result.report["episodes"][0]["source_stamps_ns"][LEFT]):
        raw = stamps[stamp].payload["rgb"]
        np.testing.assert_array_equal(_uint8(ds.hf_dataset[row][LEFT]), rectify(raw))
        np.testing.assert_array_equal(_uint8(ds.hf_dataset[row]["observation.images.wrist"]), raw)
    stored = load_dataset_calibrations(result.root)
    # Same calibration, stored under the dataset's own reference file name.
    renamed = "tactile_left_reference.png"
    assert stored["tactile_left"].reference_file == renamed
    assert stored["tactile_left"].content_hash() == calib.replace(reference_file=renamed).content_hash()


def test_video_rgb_and_lerobot_dataset_viz_data_path(tmp_path, monitor_rerun):
    """RGB as (lossy) video; LeRobot's own `lerobot-dataset-viz` loads and logs every frame of it."""
    from lerobot.scripts.lerobot_dataset_viz import visualize_dataset

    scene = _scene(seed=2, drop=(5.0, 6.0))  # no gap
    rng = np.random.default_rng(2)
    # LeRobot's AV1 encoder needs frames of at least 32x32 (smaller ones crash it with SIGFPE).
    scene["/cam/color"] = ("bgr8", stream(rng, 0.0, 1.6, 15, jitter_s=0.003, image_shape=(32, 40)))
    bag = write_bag(tmp_path / "v.bag", scene)
    result = import_rosbags(_config([bag], tmp_path / "ds", fps=10, video=True))
    assert result.num_episodes == 1
    ds = LeRobotDataset("test/bag_import", root=result.root, episodes=[0])
    assert ds.features[FRONT]["dtype"] == "video"
    out = visualize_dataset(
        ds, episode_index=0, batch_size=4, mode="local", save=True, output_dir=tmp_path / "rrd"
    )
    assert out == tmp_path / "rrd" / "test_bag_import_episode_0.rrd"
    logged = monitor_rerun.logged
    for key, shape in ((FRONT, (32, 40, 3)), (LEFT, IMG + (3,)), (RIGHT, IMG + (3,))):
        images = logged[key]
        assert len(images) == result.num_frames
        assert all(img.shape == shape and img.dtype == np.uint8 for img in images)
    # The lossless tactile frames survive LeRobot's float round trip exactly (viz truncates x*255).
    episode = result.report["episodes"][0]
    stamps = {m.stamp_ns: m for m in scene["/lvtg/left"][1]}
    first = stamps[episode["source_stamps_ns"][LEFT][0]].payload["rgb"]
    assert np.abs(logged[LEFT][0].astype(int) - first.astype(int)).max() <= 1
    assert len(logged["state"]) == result.num_frames and len(logged[ACTION]) == result.num_frames


def test_push_to_hub_with_patched_hub(tmp_path, patched_hub):
    scene = {k: v for k, v in _scene(seed=4).items() if k in ("/lvtg/right", "/joints")}
    bag = write_bag(tmp_path / "p.bag", scene)
    topics = TopicsConfig(tactile_right="/lvtg/right", state="/joints")
    result = import_rosbags(_config([bag], tmp_path / "ds", topics=topics, fps=10, push_to_hub=True))
    assert patched_hub["create_repo"][0]["repo_id"] == "test/bag_import"
    upload = patched_hub["upload_folder"][0]
    assert Path(upload["folder_path"]) == result.root and upload["repo_type"] == "dataset"
    card = patched_hub["card"][0]
    assert "lvtg-import-rosbag" in card and "tactile" in card


# Bad input -------------------------------------------------------------------------------------------


def _assert_nothing_written(parent: Path):
    assert not parent.exists() or list(parent.iterdir()) == [], list(parent.iterdir())


def test_missing_topic_names_it(tmp_path):
    scene = {k: v for k, v in _scene().items() if k != "/lvtg/right"}
    bag = write_bag(tmp_path / "m.bag", scene)
    with pytest.raises(
        DataImportError, match=r"topic '/lvtg/right' \(observation.images.tactile_right\) not found"
    ):
        import_rosbags(_config([bag], tmp_path / "out" / "ds", fps=10))
    _assert_nothing_written(tmp_path / "out")


def test_unknown_encoding_names_topic_and_encoding(tmp_path):
    rng = np.random.default_rng(5)
    msgs = stream(rng, 0.0, 0.5, 20, image_shape=IMG)
    scene = {"/cam/color": ("yuv422", msgs), "/joints": ("joints", stream(rng, 0.0, 0.5, 50, joints=JOINTS))}
    bag = write_bag(tmp_path / "e.bag", scene)
    topics = TopicsConfig(rgb="/cam/color", state="/joints")
    with pytest.raises(DataImportError, match=r"/cam/color.*unknown image encoding 'yuv422'"):
        import_rosbags(_config([bag], tmp_path / "out" / "ds", topics=topics, fps=10))
    _assert_nothing_written(tmp_path / "out")


def test_bad_message_mid_bag_leaves_nothing(tmp_path):
    """The failure happens while writing (second pass): the staged dataset is removed."""
    rng = np.random.default_rng(6)
    msgs = stream(rng, 0.0, 1.0, 20, image_shape=IMG)
    msgs[12].payload["encoding"] = "16UC1"
    scene = {"/cam/color": ("rgb8", msgs), "/joints": ("joints", stream(rng, 0.0, 1.0, 50, joints=JOINTS))}
    good = write_bag(tmp_path / "a_good.bag", _scene(seed=7))
    bad = write_bag(tmp_path / "b_bad.bag", scene)
    topics = TopicsConfig(rgb="/cam/color", state="/joints")
    with pytest.raises(
        DataImportError, match=r"b_bad.bag, topic '/cam/color', message 12: unknown image encoding"
    ):
        import_rosbags(_config([good, bad], tmp_path / "out" / "ds", topics=topics, fps=10))
    _assert_nothing_written(tmp_path / "out")


def test_no_overlap_between_streams(tmp_path):
    rng = np.random.default_rng(8)
    scene = {
        "/cam/color": ("rgb8", stream(rng, 0.0, 0.5, 20, image_shape=IMG)),
        "/joints": ("joints", stream(rng, 1.0, 1.5, 50, joints=JOINTS)),
    }
    bag = write_bag(tmp_path / "n.bag", scene)
    topics = TopicsConfig(rgb="/cam/color", state="/joints")
    with pytest.raises(
        DataImportError, match=r"n.bag: no overlap in time.*topic '/cam/color': 100.000..100.500 s"
    ):
        import_rosbags(_config([bag], tmp_path / "out" / "ds", topics=topics, fps=10))
    _assert_nothing_written(tmp_path / "out")


def test_gap_with_on_gap_error_names_topic(tmp_path):
    bag = write_bag(tmp_path / "g.bag", _scene())
    with pytest.raises(DataImportError, match=r"topic '/lvtg/left' has no message within 0.0800 s"):
        import_rosbags(_config([bag], tmp_path / "out" / "ds", fps=10, tolerance_s=0.08, on_gap="error"))
    _assert_nothing_written(tmp_path / "out")


def test_wrong_message_type_and_existing_root(tmp_path):
    bag = write_bag(tmp_path / "t.bag", _scene())
    topics = TopicsConfig(rgb="/joints")
    with pytest.raises(DataImportError, match=r"topic '/joints' .* has type sensor_msgs/msg/JointState"):
        import_rosbags(_config([bag], tmp_path / "out" / "ds", topics=topics))
    (tmp_path / "exists").mkdir()
    with pytest.raises(DataImportError, match="already exists"):
        import_rosbags(_config([bag], tmp_path / "exists"))

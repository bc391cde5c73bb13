"""End to end: LeRobot's real `record()` (through `lvtg-record`) with a robot double whose cameras include
two `lvtg` fingers reading a PNG folder and an FFV1 video, then `push_to_hub` with the Hub calls patched.

Checked against independent expectations: the features LeRobot derives, the frames the robot handed to
`record()`, the calibrated frames computed directly from the source files, and huggingface_hub's own
selection of the files an `upload_folder` of the dataset root would send."""

import json
import sys
from types import SimpleNamespace

import huggingface_hub
import numpy as np
import pytest
from huggingface_hub import HfApi
from huggingface_hub.hf_api import DEFAULT_IGNORE_PATTERNS
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from lvtg_doubles import JOINTS, LVTGTestArm
from lvtg_test_sources import ROI_SIZE, make_calibration, two_finger_sources

from lerobot_lvtg.cameras.lvtg import LVTGCameraConfig
from lerobot_lvtg.datasets.recording import lerobot_record_dataset_class, tactile_features_as_images
from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations
from lerobot_lvtg.scripts.lvtg_record import lvtg_record
from lerobot_lvtg.tactile.calibration import TactileCalibration
from lerobot_lvtg.tactile.enhance import enhance
from lerobot_lvtg.tactile.rectify import TactileRectifier

REPO_ID = "lvtg_user/lvtg_record_test"
FPS = 10
EPISODES = 2


class HubRecorder:
    """Patched `HfApi` calls: record what would be created, uploaded and tagged (no network)."""

    def __init__(self):
        self.repos, self.uploaded, self.cards, self.tags = [], [], [], []

    def install(self, monkeypatch):
        recorder = self

        def create_repo(self, repo_id, **kwargs):
            recorder.repos.append((repo_id, kwargs.get("repo_type")))
            return SimpleNamespace(repo_id=repo_id)

        def upload_folder(
            self, *, folder_path, path_in_repo=None, allow_patterns=None, ignore_patterns=None, **kw
        ):
            # huggingface_hub's own file selection for upload_folder (hf_api.py, upload_folder).
            ignore = list(ignore_patterns or []) + DEFAULT_IGNORE_PATTERNS
            operations = self._prepare_upload_folder_additions(
                folder_path, path_in_repo or "", allow_patterns=allow_patterns, ignore_patterns=ignore,
                repo_type=kw.get("repo_type"),
            )  # fmt: skip
            recorder.uploaded.extend(op.path_in_repo for op in operations)

        def card_push_to_hub(card, repo_id, **kwargs):
            recorder.cards.append(str(card))

        monkeypatch.setattr(HfApi, "create_repo", create_repo)
        monkeypatch.setattr(HfApi, "upload_folder", upload_folder)
        monkeypatch.setattr(HfApi, "create_tag", lambda self, *a, **k: recorder.tags.append(k.get("tag")))
        monkeypatch.setattr(HfApi, "delete_tag", lambda self, *a, **k: None)
        monkeypatch.setattr(huggingface_hub.DatasetCard, "push_to_hub", card_push_to_hub)
        return self


@pytest.fixture
def recorded(tmp_path, monkeypatch):
    """Record 2 episodes with LeRobot's `record()` via `lvtg_record`, pushing to a patched Hub."""
    fingers = two_finger_sources(tmp_path)
    left_cal, right_cal = fingers["left_cal"], fingers["right_cal"]
    left_frames, right_frames = fingers["left_frames"], fingers["right_frames"]
    left, right = fingers["left"], {**fingers["right"], "output": "enhanced"}
    cameras = json.dumps({"tactile_left": left, "tactile_right": right}, default=str)
    root = tmp_path / "dataset"
    # The command line of `lvtg-record`, parsed by LeRobot's parser (parser.wrap + draccus).
    argv = [
        "lvtg-record", "--robot.type=lvtg_test_arm", f"--robot.cameras={cameras}",
        f"--robot.calibration_dir={tmp_path / 'robot_cal'}", "--teleop.type=lvtg_test_teleop",
        f"--teleop.calibration_dir={tmp_path / 'teleop_cal'}", f"--dataset.repo_id={REPO_ID}",
        "--dataset.single_task=press the gel", f"--dataset.root={root}", f"--dataset.fps={FPS}",
        "--dataset.episode_time_s=1.0", "--dataset.reset_time_s=0", f"--dataset.num_episodes={EPISODES}",
        "--dataset.video=true", "--dataset.push_to_hub=true", "--dataset.no_stamp=true", "--play_sounds=false",
    ]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    hub = HubRecorder().install(monkeypatch)
    LVTGTestArm.instances.clear()
    dataset = lvtg_record()
    rect_left, rect_right = TactileRectifier(left_cal), TactileRectifier(right_cal)
    expected = {
        "tactile_left": [rect_left(f) for f in left_frames],
        # `enhance` is the plain float64 definition of the paper's enhancement (not the camera's code path).
        "tactile_right": [
            enhance(rect_right(f), right_cal.reference, right_cal.alpha, right_cal.gain) for f in right_frames
        ],
    }
    return SimpleNamespace(
        dataset=dataset, root=root, hub=hub, robot=LVTGTestArm.instances[-1], expected=expected,
        calibrations={"tactile_left": left_cal, "tactile_right": right_cal},
    )  # fmt: skip


def _uint8(image) -> np.ndarray:
    """A dataset item's CHW float [0, 1] image back to HWC uint8."""
    return (image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


def test_record_writes_a_visuo_tactile_dataset(recorded):
    reopened = LeRobotDataset(REPO_ID, root=recorded.root)
    features = reopened.meta.features
    roi_hwc = (ROI_SIZE[1], ROI_SIZE[0], 3)
    assert features[f"{OBS_IMAGES}.front"]["dtype"] == "video"  # RGB stays video
    for name in ("tactile_left", "tactile_right"):
        assert features[f"{OBS_IMAGES}.{name}"]["dtype"] == "image"  # fingers are lossless PNG
        assert tuple(features[f"{OBS_IMAGES}.{name}"]["shape"]) == roi_hwc
    assert tuple(features[OBS_STATE]["shape"]) == (len(JOINTS),) and features[OBS_STATE]["names"] == JOINTS
    assert tuple(features[ACTION]["shape"]) == (len(JOINTS),)

    # One dataset frame per observation the robot gave record(), across both episodes.
    observed = recorded.robot.observed
    assert reopened.meta.total_episodes == EPISODES
    assert reopened.num_frames == len(observed["tactile_left"]) == len(observed["tactile_right"]) > EPISODES
    for i in range(reopened.num_frames):
        item = reopened[i]
        for name in ("tactile_left", "tactile_right"):
            stored = _uint8(item[f"{OBS_IMAGES}.{name}"])
            np.testing.assert_array_equal(stored, observed[name][i])  # bit for bit what the camera returned
            assert any(np.array_equal(stored, e) for e in recorded.expected[name]), f"{name} frame {i}"
    assert item[f"{OBS_IMAGES}.front"].shape == (3, 64, 64)


def test_calibrations_travel_with_the_dataset(recorded):
    stored = load_dataset_calibrations(recorded.root)  # validates JSON, PNG and the hashes in the index
    assert set(stored) == {"tactile_left", "tactile_right"}
    for name, original in recorded.calibrations.items():
        for attr in ("camera_matrix", "dist_coeffs", "roi_corners", "reference"):
            np.testing.assert_array_equal(getattr(stored[name], attr), getattr(original, attr))
        assert (stored[name].image_size, stored[name].roi_size, stored[name].alpha, stored[name].gain) == (
            original.image_size, original.roi_size, original.alpha, original.gain,
        )  # fmt: skip
    recording = json.loads((recorded.root / "meta" / "lvtg_recording.json").read_text())
    assert {n: (c["output"], c["storage"]) for n, c in recording["cameras"].items()} == {
        "tactile_left": ("rectified", "image"), "tactile_right": ("enhanced", "image"),
    }  # fmt: skip
    assert recording["cameras"]["tactile_left"]["calibration_hash"] == stored["tactile_left"].content_hash()


def test_push_to_hub_uploads_the_calibrations_and_names_them_in_the_card(recorded):
    hub = recorded.hub
    assert hub.repos == [(REPO_ID, "dataset")]
    on_disk = {
        p.relative_to(recorded.root).as_posix()
        for p in recorded.root.rglob("*")
        if p.is_file() and not p.relative_to(recorded.root).as_posix().startswith("images/")
    }
    assert set(hub.uploaded) == on_disk and len(hub.uploaded) == len(on_disk)
    calibration_files = {
        f"meta/lvtg_calibration/{f}"
        for f in ("index.json", "tactile_left.json", "tactile_left_reference.png", "tactile_right.json",
                  "tactile_right_reference.png")
    }  # fmt: skip
    assert calibration_files | {"meta/info.json", "meta/lvtg_recording.json"} <= set(hub.uploaded)
    assert any(p.startswith("data/") and p.endswith(".parquet") for p in hub.uploaded)
    assert any(p.startswith(f"videos/{OBS_IMAGES}.front/") for p in hub.uploaded)
    assert not any("tactile" in p for p in hub.uploaded if p.startswith("videos/"))

    (card,) = hub.cards
    hashes = {n: c.content_hash() for n, c in load_dataset_calibrations(recorded.root).items()}
    for name in ("tactile_left", "tactile_right"):
        assert f"meta/lvtg_calibration/{name}.json" in card and hashes[name] in card


def test_tactile_features_need_the_camera(tmp_path):
    features = {f"{OBS_IMAGES}.front": {"dtype": "video", "shape": (8, 8, 3)}}
    with pytest.raises(KeyError, match="tactile camera 'tactile_left' has no dataset feature"):
        tactile_features_as_images(features, ["tactile_left"])


def test_resume_of_a_folder_that_is_no_dataset_is_refused_with_a_clear_error(tmp_path):
    from lerobot.scripts import lerobot_record

    from lerobot_lvtg.datasets.recording import lvtg_recording_dataset_class

    cal_path = make_calibration().save(tmp_path / "c.json")
    finger = LVTGCameraConfig(index_or_path=tmp_path, fps=30, width=96, height=72, calibration_path=cal_path)
    dataset_class = lvtg_recording_dataset_class({"tactile_left": finger})
    original_check = lerobot_record.sanity_check_dataset_robot_compatibility
    with (
        lerobot_record_dataset_class(dataset_class, ["tactile_left"]),
        pytest.raises(ValueError, match=r"`dataset.root`: .* is not a LeRobot dataset \(no meta/info.json\)"),
    ):
        lerobot_record.LeRobotDataset.resume(REPO_ID, root=tmp_path)
    assert lerobot_record.LeRobotDataset is LeRobotDataset  # restored after the block
    assert lerobot_record.sanity_check_dataset_robot_compatibility is original_check
    assert not (tmp_path / "meta").exists()
    assert isinstance(TactileCalibration.load(cal_path), TactileCalibration)

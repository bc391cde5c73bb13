"""`lvtg-record --resume=true`: a recording killed mid-episode (SIGKILL) keeps its completed episodes, and
resuming discards the partial one and appends new episodes with the same storage and calibrations.

The recording runs LeRobot's real `record()` with the robot double of `lvtg_doubles.py` (two `lvtg` fingers
reading a PNG folder and an FFV1 video, RGB `front` as AV1 video)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from lvtg_doubles import LVTGTestArm
from lvtg_test_sources import two_finger_sources

from lerobot_lvtg.cameras.lvtg import LVTGCameraConfig
from lerobot_lvtg.datasets.interrupted import recover_interrupted_recording
from lerobot_lvtg.datasets.recording import check_resume_compatible
from lerobot_lvtg.datasets.tactile_calibration import (
    load_dataset_calibrations,
    load_dataset_calibrations_by_camera,
    load_episode_calibrations,
)
from lerobot_lvtg.scripts.lvtg_record import lvtg_record
from lerobot_lvtg.tactile.calibration import CalibrationError
from lerobot_lvtg.tactile.rectify import TactileRectifier
from lerobot_lvtg.utils.errors import UsageError

pytestmark = pytest.mark.slow

REPO_ID = "lvtg_user/lvtg_resume_test"
FPS = 10
TACTILE = ("tactile_left", "tactile_right")
HERE = Path(__file__).resolve().parent


def _setup(tmp_path: Path) -> dict:
    """Sources, calibrations and the base `lvtg-record` arguments for a dataset in `tmp_path/dataset`."""
    fingers = two_finger_sources(tmp_path)
    left, right, left_cal, right_cal = (
        fingers["left"],
        fingers["right"],
        fingers["left_cal"],
        fingers["right_cal"],
    )
    left_frames, right_frames = fingers["left_frames"], fingers["right_frames"]
    cameras = {"tactile_left": left, "tactile_right": right}
    root = tmp_path / "dataset"
    return {
        "root": root,
        "cameras": cameras,
        "left_cal": left_cal,
        "expected": {
            "tactile_left": [TactileRectifier(left_cal)(f) for f in left_frames],
            "tactile_right": [TactileRectifier(right_cal)(f) for f in right_frames],
        },
    }


def _argv(setup: dict, tmp_path: Path, *extra: str) -> list[str]:
    cameras = json.dumps(setup["cameras"], default=str)
    return [
        "lvtg-record", "--robot.type=lvtg_test_arm", f"--robot.cameras={cameras}",
        f"--robot.calibration_dir={tmp_path / 'robot_cal'}", "--teleop.type=lvtg_test_teleop",
        f"--teleop.calibration_dir={tmp_path / 'teleop_cal'}", f"--dataset.repo_id={REPO_ID}",
        "--dataset.single_task=press the gel", f"--dataset.root={setup['root']}", f"--dataset.fps={FPS}",
        "--dataset.reset_time_s=0", "--dataset.video=true", "--dataset.push_to_hub=false",
        "--dataset.no_stamp=true", "--play_sounds=false", *extra,
    ]  # fmt: skip


def _record_in_process(monkeypatch, argv: list[str]) -> LVTGTestArm:
    monkeypatch.setattr(sys, "argv", argv)
    LVTGTestArm.instances.clear()
    lvtg_record()
    return LVTGTestArm.instances[-1]


def _total_episodes(root: Path) -> int:
    try:
        return json.loads((root / "meta" / "info.json").read_text())["total_episodes"]
    except (OSError, ValueError, KeyError):
        return 0


def _uint8(image) -> np.ndarray:
    return (image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


def _snapshot(root: Path) -> dict:
    """Every frame's state, action and tactile frames, read back with LeRobot's reader."""
    dataset = LeRobotDataset(REPO_ID, root=root)
    frames = []
    for i in range(dataset.num_frames):
        item = dataset[i]
        frames.append({
            "episode": int(item["episode_index"]), "frame": int(item["frame_index"]),
            OBS_STATE: item[OBS_STATE].numpy(), ACTION: item[ACTION].numpy(),
            **{name: _uint8(item[f"{OBS_IMAGES}.{name}"]) for name in TACTILE},
        })  # fmt: skip
    return {"episodes": dataset.meta.total_episodes, "frames": frames}


def test_killed_recording_resumes_and_keeps_every_completed_episode(tmp_path, monkeypatch):
    setup = _setup(tmp_path)
    root = setup["root"]
    code = (
        "import sys; sys.path[:0] = sys.argv[1:3]; import lvtg_doubles; "
        "from lerobot_lvtg.scripts.lvtg_record import main; sys.argv = sys.argv[3:]; main()"
    )
    argv = _argv(setup, tmp_path, "--dataset.episode_time_s=1.0", "--dataset.num_episodes=50")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    cmd = [sys.executable, "-c", code, str(HERE), str(HERE.parent / "cameras"), *argv]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    # Kill it while episode 2 (or later) is being recorded: its first frames are staged, not saved.
    staged = None
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            done = _total_episodes(root)
            partial = root / "images" / f"{OBS_IMAGES}.tactile_left" / f"episode-{done:06d}"
            if done >= 2 and partial.is_dir() and len(list(partial.glob("*.png"))) >= 2:
                os.kill(proc.pid, signal.SIGKILL)
                staged = partial
                break
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            proc.kill()
        stderr = proc.communicate()[1].decode(errors="replace")
    assert staged is not None, f"the recording ended before it was killed:\n{stderr[-3000:]}"
    assert proc.returncode == -signal.SIGKILL

    before = _snapshot(root)  # the completed episodes load as they are, before any repair
    completed = before["episodes"]
    assert completed >= 2 and {f["episode"] for f in before["frames"]} == set(range(completed))
    assert staged.is_dir()  # the partial episode's frames are still there

    # Resume with LeRobot's own flag and two more episodes.
    robot = _record_in_process(
        monkeypatch,
        _argv(setup, tmp_path, "--resume=true", "--dataset.episode_time_s=0.5", "--dataset.num_episodes=2"),
    )
    after = _snapshot(root)
    assert after["episodes"] == completed + 2
    old = [f for f in after["frames"] if f["episode"] < completed]
    new = [f for f in after["frames"] if f["episode"] >= completed]
    assert len(old) == len(before["frames"])
    for a, b in zip(old, before["frames"], strict=True):  # every completed episode intact, bit for bit
        assert (a["episode"], a["frame"]) == (b["episode"], b["frame"])
        for key in (OBS_STATE, ACTION, *TACTILE):
            np.testing.assert_array_equal(a[key], b[key])
    # The partial episode is gone: the resumed episodes hold exactly what the resumed robot observed.
    assert len(new) == len(robot.observed["tactile_left"]) > 0
    assert {f["episode"] for f in new} == {completed, completed + 1}
    for name in TACTILE:
        for f, observed in zip(new, robot.observed[name], strict=True):
            np.testing.assert_array_equal(f[name], observed)
    for f in after["frames"][:: max(1, len(after["frames"]) // 12)]:  # a few frames against the sources
        for name in TACTILE:
            assert any(np.array_equal(f[name], e) for e in setup["expected"][name]), (name, f["episode"])
    # Same storage and the same calibrations.
    features = LeRobotDataset(REPO_ID, root=root).meta.features
    assert {features[f"{OBS_IMAGES}.{n}"]["dtype"] for n in TACTILE} == {"image"}
    assert features[f"{OBS_IMAGES}.front"]["dtype"] == "video"
    assert set(load_dataset_calibrations(root)) == set(TACTILE)
    assert not (root / "meta" / "lvtg_calibration" / "sessions.json").exists()
    assert not any((root / "images").rglob("*.png"))
    assert not list(root.glob("tmp*"))
    # One data file per completed episode, each complete (a footer, the episode's frames).
    data_files = sorted((root / "data").rglob("*.parquet"))
    assert sum(pq.read_metadata(p).num_rows for p in data_files) == len(after["frames"])


def test_resume_refuses_a_changed_calibration_unless_stored_per_episode(tmp_path, monkeypatch):
    setup = _setup(tmp_path)
    root = setup["root"]
    _record_in_process(
        monkeypatch, _argv(setup, tmp_path, "--dataset.episode_time_s=0.3", "--dataset.num_episodes=1")
    )
    info_before = (root / "meta" / "info.json").read_text()
    # A re-calibrated left finger: another alpha.
    changed_path = setup["left_cal"].replace(alpha=0.5).save(tmp_path / "calib2" / "left.json")
    setup["cameras"]["tactile_left"] = {**setup["cameras"]["tactile_left"], "calibration_path": changed_path}
    resume = ["--resume=true", "--dataset.episode_time_s=0.3", "--dataset.num_episodes=1"]
    with pytest.raises(
        CalibrationError, match=r"camera 'tactile_left'.*alpha 0.8 -> 0.5.*--per_episode_calibration"
    ):
        _record_in_process(monkeypatch, _argv(setup, tmp_path, *resume))
    assert (root / "meta" / "info.json").read_text() == info_before  # nothing recorded, nothing changed

    _record_in_process(monkeypatch, _argv(setup, tmp_path, *resume, "--per_episode_calibration=true"))
    per_episode = load_episode_calibrations(root)
    assert [c.alpha for c in per_episode["tactile_left"]] == [0.8, 0.5]
    assert [c.alpha for c in per_episode["tactile_right"]] == [0.6, 0.6]
    # One transform cannot serve the left finger any more: consumers refuse it, naming the episodes.
    calibrations, errors = load_dataset_calibrations_by_camera(root)
    assert set(calibrations) == {"tactile_right"}
    assert "recorded with 2 calibrations (episode 0: " in str(errors["tactile_left"])
    with pytest.raises(CalibrationError, match="camera 'tactile_left' was recorded with 2 calibrations"):
        load_dataset_calibrations(root)
    assert LeRobotDataset(REPO_ID, root=root).meta.total_episodes == 2


def test_resume_checks_output_storage_and_the_dataset(tmp_path, monkeypatch):
    setup = _setup(tmp_path)
    root = setup["root"]
    _record_in_process(
        monkeypatch, _argv(setup, tmp_path, "--dataset.episode_time_s=0.3", "--dataset.num_episodes=1")
    )
    cameras = {
        name: LVTGCameraConfig(**{k: v for k, v in cfg.items() if k != "type"})
        for name, cfg in setup["cameras"].items()
    }
    from lerobot_lvtg.datasets.recording import load_calibrations

    calibrations = load_calibrations(cameras)
    assert check_resume_compatible(root, cameras, calibrations) == {}
    with pytest.raises(UsageError, match=r"`tactile_video`: camera 'tactile_left' is stored as 'image'"):
        check_resume_compatible(root, cameras, calibrations, tactile_video=True)
    enhanced = {
        **cameras,
        "tactile_right": LVTGCameraConfig(**{**vars(cameras["tactile_right"]), "output": "enhanced"}),
    }
    with pytest.raises(UsageError, match=r"`robot.cameras.tactile_right.output`: 'enhanced'.*'rectified'"):
        check_resume_compatible(root, enhanced, calibrations)
    with pytest.raises(UsageError, match=r"lvtg cameras \['tactile_left'\] are not those"):
        check_resume_compatible(root, {"tactile_left": cameras["tactile_left"]}, calibrations)
    with pytest.raises(UsageError, match="is not a LeRobot dataset"):
        _record_in_process(
            monkeypatch, _argv({**setup, "root": tmp_path / "nothing"}, tmp_path, "--resume=true")
        )


def test_recovery_after_a_kill_while_saving(tmp_path, monkeypatch):
    """Killed between LeRobot's info.json update and the episode's metadata: the episode is dropped cleanly."""
    setup = _setup(tmp_path)
    root = setup["root"]
    _record_in_process(
        monkeypatch, _argv(setup, tmp_path, "--dataset.episode_time_s=0.3", "--dataset.num_episodes=2")
    )
    first_length = len(LeRobotDataset(REPO_ID, root=root, episodes=[0]))
    # What such a kill leaves: the last episode's data file without its footer, no metadata for it, and
    # info.json / stats.json already counting it.
    (last_meta,) = [
        p for p in (root / "meta" / "episodes").rglob("*.parquet") if p.name == "file-001.parquet"
    ]
    last_meta.unlink()
    last_data = root / "data" / "chunk-000" / "file-001.parquet"
    last_data.write_bytes(last_data.read_bytes()[:-100])
    assert _total_episodes(root) == 2

    removed = recover_interrupted_recording(root)
    assert any("file-001.parquet" in r for r in removed) and any("info.json totals 2" in r for r in removed)
    dataset = LeRobotDataset(REPO_ID, root=root)
    assert (dataset.meta.total_episodes, dataset.num_frames) == (1, first_length)
    assert int(dataset.meta.stats[OBS_STATE]["count"][0]) == first_length
    assert not (root / "videos" / f"{OBS_IMAGES}.front" / "chunk-000" / "file-001.mp4").exists()
    assert recover_interrupted_recording(root) == []  # nothing left to do

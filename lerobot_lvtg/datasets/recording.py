"""Recording with LVTG fingers: lossless tactile storage and the calibrations stored in the dataset.

LeRobot's `record()` (lerobot/scripts/lerobot_record.py) builds the dataset features with one
`use_videos=cfg.dataset.video` for every camera (via `hw_to_dataset_features` in `record()`) and creates the
dataset with `LeRobotDataset.create` (in `record()`). With `--dataset.video=true` the tactile frames would go
through the AV1 encoder (crf 30, yuv420p), which removes most of the few-grey-level contact signal
(`benchmarks/bench_tactile_storage.py`); with `--dataset.video=false` the RGB cameras are stored as PNG
too. And `record()` has no place where the cameras' calibrations could be written into the dataset.

`record_with_lvtg()` therefore runs LeRobot's own `record()` unchanged, with `LeRobotDataset` replaced in
that module, for the duration of the call, by a subclass (`lvtg_recording_dataset_class`) that

* stores the tactile cameras' frames as lossless PNG images (dtype "image") while the other cameras stay
  video (unless `tactile_video=True`),
* writes every finger's calibration into `<root>/meta/lvtg_calibration/` at creation (TACTILE's
  `save_dataset_calibrations`: JSON + content hash + reference PNG), plus `meta/lvtg_recording.json`
  (output mode and storage per finger), before the first frame, so `push_to_hub` (which uploads the
  whole root except `images/`) always uploads them, and
* names the calibrations in the dataset card written by `push_to_hub`,
* closes the data and episode-metadata files after every saved episode, so a killed recording keeps
  every completed episode (`lerobot_lvtg.datasets.interrupted`), and
* resumes (`--resume=true`): removes what an interrupted episode left, checks that the fingers, their
  output and storage and their calibrations are those the dataset was recorded with (a changed
  calibration is refused, naming the camera and what differs, unless `per_episode_calibration=True`
  records it for the new episodes in `meta/lvtg_calibration/sessions.json`), then appends episodes.
"""

from __future__ import annotations

import contextlib
import copy
import json
import logging
from collections.abc import Iterator
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_lvtg.cameras.lvtg.configuration_lvtg import LVTGCameraConfig
from lerobot_lvtg.constants import camera_key
from lerobot_lvtg.datasets.interrupted import make_episode_durable, recover_interrupted_recording
from lerobot_lvtg.datasets.tactile_calibration import (
    INDEX_FILE,
    SESSIONS_FILE,
    calibration_differences,
    dataset_calibration_dir,
    load_dataset_calibrations,
    load_episode_calibrations,
    save_dataset_calibrations,
    save_session_calibrations,
)
from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.utils.errors import UsageError
from lerobot_lvtg.utils.io import write_json_atomic
from lerobot_lvtg.utils.scheduling import demote_realtime_threads
from lerobot_lvtg.utils.values import require_finite_frame

logger = logging.getLogger(__name__)

RECORDING_FILE = "lvtg_recording.json"
RECORDING_VERSION = 1


def find_lvtg_cameras(robot_config: Any) -> dict[str, LVTGCameraConfig]:
    """The `lvtg` cameras of a robot config, by camera name (its `cameras` dict, after config merging)."""
    cameras = getattr(robot_config, "cameras", None) or {}
    found = {name: cam for name, cam in cameras.items() if isinstance(cam, LVTGCameraConfig)}
    # Robots that nest arm configs (bimanual ones) keep cameras inside them; report what we cannot map.
    if is_dataclass(robot_config):
        for f in fields(robot_config):
            nested = getattr(robot_config, f.name, None)
            if is_dataclass(nested) and any(
                isinstance(c, LVTGCameraConfig) for c in (getattr(nested, "cameras", None) or {}).values()
            ):
                raise ValueError(
                    f"`robot.{f.name}.cameras` has lvtg cameras: lvtg-record only handles cameras in "
                    "`robot.cameras` (the dataset key of nested cameras depends on the robot)."
                )
    return found


def load_calibrations(cameras: dict[str, LVTGCameraConfig]) -> dict[str, TactileCalibration]:
    """Each finger's calibration file, loaded and validated (fingers without one are skipped, with a warning)."""
    calibrations = {}
    for name, cam in cameras.items():
        if cam.calibration_path is None:
            logger.warning(
                f"camera {name!r} has no calibration_path: the dataset will not carry its calibration"
            )
            continue
        calibrations[name] = TactileCalibration.load(cam.calibration_path)
    return calibrations


def tactile_features_as_images(features: dict[str, dict], camera_names: list[str]) -> dict[str, dict]:
    """A copy of dataset `features` where the given cameras are stored as lossless images, not video."""
    features = copy.deepcopy(features)
    for name in camera_names:
        key = camera_key(name)
        if key not in features:
            raise KeyError(
                f"tactile camera {name!r} has no dataset feature {key!r}; features: {sorted(features)}"
            )
        features[key]["dtype"] = "image"
    return features


def write_recording_metadata(
    root: str | Path,
    cameras: dict[str, LVTGCameraConfig],
    calibrations: dict[str, TactileCalibration],
    features: dict[str, dict],
) -> Path:
    """Store the calibrations (`save_dataset_calibrations`) and `meta/lvtg_recording.json` in a dataset."""
    root = Path(root)
    hashes = {}
    if calibrations:
        save_dataset_calibrations(root, calibrations)
        # The hashes of the copies stored in the dataset (their reference file name differs).
        hashes = {name: cal.content_hash() for name, cal in load_dataset_calibrations(root).items()}
    content = {"version": RECORDING_VERSION, "cameras": {}}
    for name, cam in cameras.items():
        key = camera_key(name)
        content["cameras"][name] = {
            "feature": key,
            "output": cam.output,
            "storage": features[key]["dtype"],
            "capture_size": [cam.width, cam.height],
            "capture_fps": cam.fps,
            "calibration": f"meta/{dataset_calibration_dir(root).name}/{name}.json"
            if name in hashes
            else None,
            "calibration_hash": hashes.get(name),
        }
    path = root / "meta" / RECORDING_FILE
    write_json_atomic(path, content)
    return path


def dataset_card_description(root: str | Path) -> str:
    """Markdown naming the tactile cameras, their storage and calibration (for the dataset card)."""
    path = Path(root) / "meta" / RECORDING_FILE
    if not path.is_file():
        return ""
    content = json.loads(path.read_text())
    lines = [
        "Visuo-tactile dataset recorded with LVTG tactile fingers (`lerobot_lvtg`, distribution "
        "`lerobot_policy_lvtg`). Each finger's calibration (fisheye intrinsics, gel ROI, no-contact "
        "reference, alpha) travels with the data in `meta/lvtg_calibration/`; load it with "
        "`lerobot_lvtg.datasets.tactile_calibration.load_dataset_calibrations(root)`.",
        "",
        "| camera | frames | stored as | calibration | sha256 |",
        "| --- | --- | --- | --- | --- |",
    ]
    for _name, entry in content["cameras"].items():
        storage = "lossless PNG" if entry["storage"] == "image" else "video (lossy)"
        lines.append(
            f"| `{entry['feature']}` | {entry['output']} | {storage} | `{entry['calibration'] or 'none'}` | "
            f"`{entry['calibration_hash'] or '-'}` |"
        )
    return "\n".join(lines)


def check_resume_compatible(
    root: str | Path,
    cameras: dict[str, LVTGCameraConfig],
    calibrations: dict[str, TactileCalibration],
    tactile_video: bool = False,
    per_episode_calibration: bool = False,
) -> dict[str, TactileCalibration]:
    """Check that a resumed recording adds episodes like those already in the dataset at `root`.

    Returns the calibrations that changed since the dataset's last session (empty unless
    `per_episode_calibration`).

    Raises:
        UsageError: The fingers, their output mode or their storage differ from the dataset's.
        CalibrationError: A finger's calibration differs from the one its episodes were recorded with (the
            camera and the differing fields are named), and `per_episode_calibration` is false.
    """
    root = Path(root)
    recording_path = root / "meta" / RECORDING_FILE
    if not recording_path.is_file():
        if cameras:
            raise UsageError(
                f"`dataset.root`: {root} was not recorded with lvtg-record (no meta/{RECORDING_FILE}), so its "
                f"tactile storage and calibrations are unknown: record into a new dataset"
            )
        return {}
    recorded = json.loads(recording_path.read_text())["cameras"]
    if set(recorded) != set(cameras):
        raise UsageError(
            f"`robot.cameras`: the lvtg cameras {sorted(cameras)} are not those {root} was recorded with "
            f"({sorted(recorded)})"
        )
    storage = "video" if tactile_video else "image"
    for name, cam in cameras.items():
        entry = recorded[name]
        if entry["output"] != cam.output:
            raise UsageError(
                f"`robot.cameras.{name}.output`: {cam.output!r}, but the dataset's {name} frames are "
                f"{entry['output']!r}"
            )
        if entry["storage"] != storage:
            raise UsageError(
                f"`tactile_video`: camera {name!r} is stored as {entry['storage']!r} in {root}, this session "
                f"would store {storage!r}; pass --tactile_video={str(entry['storage'] == 'video').lower()}"
            )
    previous = {n: cals[-1] for n, cals in load_episode_calibrations(root).items() if cals}
    if not previous:  # no episode completed yet: the calibrations of the index
        previous = load_dataset_calibrations(root)
    changed = {}
    for name in cameras:
        old, new = previous.get(name), calibrations.get(name)
        if old is None and new is None:
            continue
        if old is None or new is None:
            raise CalibrationError(
                f"camera {name!r}: the dataset {'has no' if old is None else 'has a'} calibration for it, this "
                f"session {'has one' if old is None else 'has none'} (`robot.cameras.{name}.calibration_path`)"
            )
        differences = calibration_differences(old, new)
        if not differences:
            continue
        if not per_episode_calibration:
            where = SESSIONS_FILE if (dataset_calibration_dir(root) / SESSIONS_FILE).is_file() else INDEX_FILE
            raise CalibrationError(
                f"camera {name!r}: calibration {cameras[name].calibration_path} differs from the one "
                f"{root} was recorded with (meta/{dataset_calibration_dir(root).name}/{where}): "
                + "; ".join(differences)
                + ". Use the original calibration file, record into a new dataset, or pass "
                "--per_episode_calibration=true to store it for the new episodes"
            )
        changed[name] = new
    return changed


def lvtg_recording_dataset_class(
    cameras: dict[str, LVTGCameraConfig], tactile_video: bool = False, per_episode_calibration: bool = False
) -> type[LeRobotDataset]:
    """A `LeRobotDataset` subclass whose `create` stores the given fingers losslessly with calibrations.

    Calibrations are loaded (and validated) here, before any device is opened.
    """
    calibrations = load_calibrations(cameras)
    names = list(cameras)

    class LVTGRecordingDataset(LeRobotDataset):
        """`LeRobotDataset` that stores LVTG fingers losslessly and carries their calibrations."""

        @classmethod
        def create(cls, repo_id: str, fps: int, features: dict, *args: Any, **kwargs: Any) -> LeRobotDataset:
            if not tactile_video:
                features = tactile_features_as_images(features, names)
            dataset = super().create(repo_id, fps, features, *args, **kwargs)
            write_recording_metadata(dataset.root, cameras, calibrations, dataset.features)
            return dataset

        def add_frame(self, frame: dict) -> None:
            # A NaN / inf state or action (a motor read gone wrong) would poison `meta/stats.json`.
            buffer = getattr(getattr(self, "writer", None), "episode_buffer", None) or {}
            where = f"dataset {self.root}, episode {self.meta.total_episodes}, frame {buffer.get('size', 0)}"
            require_finite_frame(frame, where)
            super().add_frame(frame)

        def save_episode(self, *args: Any, **kwargs: Any) -> None:
            super().save_episode(*args, **kwargs)
            demote_realtime_threads()  # the video encoder's real-time threads (`utils/scheduling.py`)
            make_episode_durable(self)

        @classmethod
        def resume(cls, repo_id: str, root: str | Path | None = None, **kwargs: Any) -> LeRobotDataset:
            if root is None:
                raise UsageError("`dataset.root`: --resume=true needs the folder of the dataset to append to")
            if not (Path(root) / "meta" / "info.json").is_file():
                raise UsageError(
                    f"`dataset.root`: {root} is not a LeRobot dataset (no meta/info.json): nothing to resume"
                )
            recover_interrupted_recording(root)
            changed = check_resume_compatible(
                root, cameras, calibrations, tactile_video, per_episode_calibration
            )
            dataset = super().resume(repo_id, root=root, **kwargs)
            if changed:
                save_session_calibrations(dataset.root, dataset.meta.total_episodes, changed)
                logger.warning(
                    f"{sorted(changed)}: calibration changed; episodes from {dataset.meta.total_episodes} on use "
                    f"the new one (meta/{dataset_calibration_dir(dataset.root).name}/{SESSIONS_FILE})"
                )
            logger.info(f"resuming {dataset.root} after episode {dataset.meta.total_episodes - 1}")
            return dataset

        def push_to_hub(self, *args: Any, **kwargs: Any) -> None:
            description = dataset_card_description(self.root)
            if description:
                kwargs.setdefault("dataset_description", description)
            super().push_to_hub(*args, **kwargs)

    return LVTGRecordingDataset


@contextlib.contextmanager
def lerobot_record_dataset_class(
    dataset_class: type[LeRobotDataset], tactile_image_cameras: list[str] | None = None
) -> Iterator[None]:
    """Make LeRobot's `record()` use `dataset_class` for `LeRobotDataset` within the block.

    `record()` checks a resumed dataset against features built with one `use_videos` for every camera;
    within the block that check sees `tactile_image_cameras` as the lossless images they are stored as.
    """
    from lerobot.scripts import lerobot_record

    original, original_check = (
        lerobot_record.LeRobotDataset,
        lerobot_record.sanity_check_dataset_robot_compatibility,
    )

    def sanity_check(dataset, robot, fps, features):
        original_check(dataset, robot, fps, tactile_features_as_images(features, tactile_image_cameras or []))

    lerobot_record.LeRobotDataset = dataset_class
    lerobot_record.sanity_check_dataset_robot_compatibility = sanity_check
    try:
        yield
    finally:
        lerobot_record.LeRobotDataset = original
        lerobot_record.sanity_check_dataset_robot_compatibility = original_check


def record_with_lvtg(
    cfg: Any, tactile_video: bool = False, per_episode_calibration: bool = False, **record_kwargs: Any
) -> LeRobotDataset:
    """Run LeRobot's `record(cfg)` with the LVTG fingers stored losslessly and their calibrations saved.

    Args:
        cfg: LeRobot's `RecordConfig` (exactly that type: `parser.wrap` re-parses the CLI otherwise).
        tactile_video: Store the fingers as video like the other cameras (lossy with the default AV1).
        per_episode_calibration: On `--resume`, accept a calibration that changed since the dataset was
            recorded and store it for the new episodes (otherwise it is refused).
        record_kwargs: Passed to `record()` (the optional processor pipelines).

    Returns:
        The recorded dataset, as `record()` returns it.
    """
    from lerobot.scripts.lerobot_record import RecordConfig, record

    if type(cfg) is not RecordConfig:
        raise TypeError(f"cfg must be a lerobot RecordConfig, got {type(cfg).__name__}")
    cameras = find_lvtg_cameras(cfg.robot)
    if not cameras:
        logger.warning("the robot has no `lvtg` cameras: recording as plain lerobot-record would")
    dataset_class = lvtg_recording_dataset_class(
        cameras, tactile_video=tactile_video, per_episode_calibration=per_episode_calibration
    )
    with lerobot_record_dataset_class(dataset_class, [] if tactile_video else list(cameras)):
        return record(cfg, **record_kwargs)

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
* names the calibrations in the dataset card written by `push_to_hub`.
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
from lerobot.utils.constants import OBS_IMAGES

from lerobot_lvtg.cameras.lvtg.configuration_lvtg import LVTGCameraConfig
from lerobot_lvtg.datasets.tactile_calibration import (
    dataset_calibration_dir,
    load_dataset_calibrations,
    save_dataset_calibrations,
)
from lerobot_lvtg.tactile.calibration import TactileCalibration
from lerobot_lvtg.utils.io import write_json_atomic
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
        key = f"{OBS_IMAGES}.{name}"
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
        key = f"{OBS_IMAGES}.{name}"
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


def lvtg_recording_dataset_class(
    cameras: dict[str, LVTGCameraConfig], tactile_video: bool = False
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

        @classmethod
        def resume(cls, *args: Any, **kwargs: Any) -> LeRobotDataset:
            # `record()` checks a resumed dataset against features built with one `use_videos` for all
            # cameras (in `record()`), which a mixed image/video dataset never matches.
            raise ValueError(
                "lvtg-record does not support --resume=true: record into a new dataset and merge them."
            )

        def push_to_hub(self, *args: Any, **kwargs: Any) -> None:
            description = dataset_card_description(self.root)
            if description:
                kwargs.setdefault("dataset_description", description)
            super().push_to_hub(*args, **kwargs)

    return LVTGRecordingDataset


@contextlib.contextmanager
def lerobot_record_dataset_class(dataset_class: type[LeRobotDataset]) -> Iterator[None]:
    """Make LeRobot's `record()` use `dataset_class` for `LeRobotDataset` within the block."""
    from lerobot.scripts import lerobot_record

    original = lerobot_record.LeRobotDataset
    lerobot_record.LeRobotDataset = dataset_class
    try:
        yield
    finally:
        lerobot_record.LeRobotDataset = original


def record_with_lvtg(cfg: Any, tactile_video: bool = False, **record_kwargs: Any) -> LeRobotDataset:
    """Run LeRobot's `record(cfg)` with the LVTG fingers stored losslessly and their calibrations saved.

    Args:
        cfg: LeRobot's `RecordConfig` (exactly that type: `parser.wrap` re-parses the CLI otherwise).
        tactile_video: Store the fingers as video like the other cameras (lossy with the default AV1).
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
    dataset_class = lvtg_recording_dataset_class(cameras, tactile_video=tactile_video)
    with lerobot_record_dataset_class(dataset_class):
        return record(cfg, **record_kwargs)

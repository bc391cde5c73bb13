"""Writing an imported `LeRobotDataset`: staged in a temporary folder, renamed into place on success.

Both importers go through `StagedDataset`: LeRobot's own `create` / `add_frame` / `save_episode` /
`finalize` write into a hidden sibling folder `.<name>.tmp-<pid>`; `commit()` then stores the
tactile calibrations (`save_dataset_calibrations`), the import report (`meta/lvtg_import.json`) and the
dataset card (`README.md`, from LeRobot's `create_lerobot_dataset_card`) and renames the folder to the
requested root. Any error before that removes the staging folder, so a failed import leaves nothing.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.utils.constants import HF_LEROBOT_HOME

from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT
from lerobot_lvtg.data_import.errors import DataImportError
from lerobot_lvtg.utils.io import StagedDir
from lerobot_lvtg.utils.paths import require_writable_dir
from lerobot_lvtg.utils.scheduling import demote_realtime_threads
from lerobot_lvtg.utils.values import require_finite_frame

IMPORT_REPORT_FILE = "lvtg_import.json"
IMAGE_NAMES = ["height", "width", "channels"]
# LeRobot's default video encoder (libsvtav1) dies with SIGFPE on frames below this size (measured:
# 16x16 crashes, 32x32 encodes), so smaller cameras are refused up front instead.
MIN_VIDEO_SIZE = 32
CARD_TAGS = ["lvtg", "tactile", "visuo-tactile"]


@dataclass
class ImportDatasetConfig:
    """Where and how the imported dataset is written.

    Args:
        repo_id: Dataset id, `<hf_user>/<name>` (also the Hub repository when pushing).
        single_task: Task description stored with every frame (LeRobot needs one per frame).
        root: Output folder; must not exist. Defaults to `$HF_LEROBOT_HOME/<repo_id>`.
        video: Store RGB cameras as video (LeRobot's default AV1, lossy). Tactile cameras are always
            stored losslessly as PNG images, whatever this says.
        robot_type: Robot type written to `meta/info.json`.
        private: Create the Hub repository as private when pushing.
        tags: Extra dataset-card tags.
        license: License identifier of the dataset card.
        image_writer_threads: Threads that encode PNG frames in the background (LeRobot's image writer;
            PNG encoding is most of an import's time). 0 encodes in the calling thread.
    """

    repo_id: str = ""
    single_task: str = ""
    root: Path | None = None
    video: bool = True
    robot_type: str | None = None
    private: bool = False
    tags: list[str] = field(default_factory=list)
    license: str = "apache-2.0"
    image_writer_threads: int = 4

    def resolved_root(self) -> Path:
        """The output folder (`root`, or LeRobot's default location for `repo_id`)."""
        return Path(self.root) if self.root is not None else HF_LEROBOT_HOME / self.repo_id

    def validate(self) -> None:
        """Check the fields that LeRobot would otherwise reject late (after the data has been read)."""
        if not self.repo_id:
            raise DataImportError("`dataset.repo_id` is required (e.g. --dataset.repo_id=user/lvtg_import)")
        if not self.single_task:
            raise DataImportError("`dataset.single_task` is required (the task description of every frame)")
        root = self.resolved_root()
        if root.exists():
            raise DataImportError(f"output folder {root} already exists; choose a new `dataset.root`")
        # The dataset is staged beside `root` and renamed into place: its parent must be writable.
        require_writable_dir(root, "dataset.root")


@dataclass
class CalibrationPaths:
    """Calibration files (`lvtg-calibrate` output) of the two fingers.

    Args:
        tactile_left: Calibration of the left finger, or None.
        tactile_right: Calibration of the right finger, or None.
    """

    tactile_left: Path | None = None
    tactile_right: Path | None = None

    def load(self) -> dict:
        """The calibrations given, by camera name, loaded and validated with `TactileCalibration.load`."""
        from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration

        out = {}
        for camera, path in ((TACTILE_LEFT, self.tactile_left), (TACTILE_RIGHT, self.tactile_right)):
            if path is None:
                continue
            try:
                out[camera] = TactileCalibration.load(path)
            except CalibrationError as e:
                raise DataImportError(f"`calibration.{camera}`: {e}") from e
        return out


def image_feature(shape: tuple[int, int, int], video: bool) -> dict:
    """A LeRobot image feature spec; `video=False` stores PNG frames in the parquet files (lossless)."""
    return {
        "dtype": "video" if video else "image",
        "shape": tuple(int(s) for s in shape),
        "names": IMAGE_NAMES,
    }


def vector_feature(names: list[str]) -> dict:
    """A float32 vector feature spec with one name per entry."""
    return {"dtype": "float32", "shape": (len(names),), "names": list(names)}


class StagedDataset:
    """A `LeRobotDataset` written in a temporary sibling of `cfg.root`, renamed into place by `commit()`.

    Use as a context manager: leaving the block with an exception (or without `commit()`) removes the
    staging folder.

    Args:
        cfg: Output settings (validated here: the root must not exist).
        fps: Frame rate of the dataset.
        features: LeRobot feature spec.
    """

    def __init__(self, cfg: ImportDatasetConfig, fps: int, features: dict[str, dict]):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        cfg.validate()
        for key, ft in features.items():
            if ft["dtype"] == "video" and min(ft["shape"][:2]) < MIN_VIDEO_SIZE:
                raise DataImportError(
                    f"{key}: {ft['shape'][1]}x{ft['shape'][0]} frames are too small for LeRobot's video encoder "
                    f"(needs >= {MIN_VIDEO_SIZE} px per side); use --dataset.video=false to store them as images"
                )
        self.cfg = cfg
        self.root = cfg.resolved_root()
        self._stage = StagedDir(self.root, create=False)  # LeRobotDataset.create makes the folder
        self.staging = self._stage.path
        self.features = features
        self.num_episodes = 0
        self._frames_in_episode = 0
        self._committed = False
        use_videos = any(ft["dtype"] == "video" for ft in features.values())
        try:
            self.dataset = LeRobotDataset.create(
                repo_id=cfg.repo_id,
                fps=fps,
                features=features,
                root=self.staging,
                robot_type=cfg.robot_type,
                use_videos=use_videos,
                image_writer_threads=max(0, int(cfg.image_writer_threads)),
            )
        except BaseException:
            self.abort()
            raise

    def __enter__(self) -> StagedDataset:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._committed:
            self.abort()

    def add_frame(self, frame: dict) -> None:
        """Append one frame (feature key -> array) to the current episode; states and actions must be finite.

        Raises:
            NonFiniteValueError: A state or action value is NaN or infinite (nothing is written).
        """
        require_finite_frame(frame, f"episode {self.num_episodes}, frame {self._frames_in_episode}")
        self.dataset.add_frame({**frame, "task": self.cfg.single_task})
        self._frames_in_episode += 1

    def save_episode(self) -> None:
        """Close the current episode (no-op when it has no frames)."""
        if self._frames_in_episode:
            self.dataset.save_episode()
            demote_realtime_threads()  # the video encoder's real-time threads (`utils/scheduling.py`)
            self.num_episodes += 1
            self._frames_in_episode = 0

    def commit(self, calibrations: dict, report: dict, description: str) -> Path:
        """Finalize, store calibrations, report and card, and rename the folder to the output root."""
        from lerobot.datasets.utils import create_lerobot_dataset_card

        from lerobot_lvtg.datasets.tactile_calibration import save_dataset_calibrations

        self.save_episode()
        if self.num_episodes == 0:
            raise DataImportError("nothing to write: no episode had any accepted frame")
        self.dataset.finalize()
        if calibrations:
            save_dataset_calibrations(self.staging, calibrations)
        (self.staging / "meta" / IMPORT_REPORT_FILE).write_text(json.dumps(report, indent=2))
        card = create_lerobot_dataset_card(
            tags=CARD_TAGS + list(self.cfg.tags),
            dataset_info=self.dataset.meta.info,
            license=self.cfg.license,
            repo_id=self.cfg.repo_id,
            dataset_description=description,
        )
        card.save(str(self.staging / "README.md"))
        # LeRobot leaves the (empty) per-frame image folders behind; they are never uploaded.
        shutil.rmtree(self.staging / "images", ignore_errors=True)
        if self.root.exists():
            raise DataImportError(f"output folder {self.root} appeared while importing; not overwriting it")
        self._stage.commit()
        self._committed = True
        logging.info(f"Wrote {self.num_episodes} episodes to {self.root}")
        return self.root

    def abort(self) -> None:
        """Close LeRobot's writers and remove the staging folder."""
        dataset = getattr(self, "dataset", None)
        if dataset is not None:
            # LeRobot buffers episode metadata and flushes it in `finalize()`, which its `__del__` also
            # calls: close it now, or the flush recreates the removed folder.
            with contextlib.suppress(Exception):
                dataset.clear_episode_buffer()
            with contextlib.suppress(Exception):
                dataset.finalize()
            self.dataset = None
        self._stage.abort()


def push_dataset(root: Path, cfg: ImportDatasetConfig, description: str) -> None:
    """Push a committed dataset with LeRobot's `LeRobotDataset.push_to_hub` (card included)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(cfg.repo_id, root=root)
    dataset.push_to_hub(
        tags=CARD_TAGS + list(cfg.tags),
        license=cfg.license,
        private=cfg.private,
        dataset_description=description,
    )

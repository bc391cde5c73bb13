"""ACT/ALOHA-style HDF5 episodes -> `LeRobotDataset` (one file per episode, one episode per file).

Layouts (`--layout`), each a default mapping from HDF5 dataset paths to LeRobot features:

* ``aloha`` (ACT, ALOHA, and FreeTacMan, which keeps its tactile cameras beside the RGB ones):
  ``/observations/qpos`` -> ``observation.state``, ``/action`` -> ``action``, and every dataset under
  ``/observations/images/<cam>`` -> ``observation.images.<cam>``;
* ``tactileact`` (TactileACT): ``/observations/position`` -> ``observation.state``,
  ``/goal_position`` -> ``action``, and the cameras under ``/observations/images``. Its GelSight group
  holds float depth/strain maps, not gel images, and is not imported.

``--tactile_cameras='{gel_left: tactile_left}'`` renames HDF5 cameras to LVTG finger names (a camera
whose name starts with "tactile" is tactile already); tactile cameras are always stored losslessly.
``--mapping='{/observations/qpos: observation.state, ...}'`` replaces the layout's mapping entirely.

Images are uint8 (T, H, W, 3) (or (T, H, W) grey, replicated to RGB) or, when ALOHA's ``compress``
attribute is set, rows of JPEG/PNG bytes (T, L) padded with zeros; decoded images keep the channel
order they were written with (ACT records RGB and encodes it with OpenCV, so decoding gives RGB back).
Vectors are (T, D) or (T,) numbers stored as float32. Every mapped dataset of an episode must have
the same length T.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_lvtg.constants import camera_key, is_tactile_key
from lerobot_lvtg.data_import.decode import decode_encoded_image
from lerobot_lvtg.data_import.errors import DataImportError
from lerobot_lvtg.data_import.writer import (
    CalibrationPaths,
    ImportDatasetConfig,
    StagedDataset,
    image_feature,
    push_dataset,
    vector_feature,
)
from lerobot_lvtg.utils.values import first_non_finite

LAYOUTS = {
    "aloha": {"state": "/observations/qpos", "action": "/action", "images": "/observations/images"},
    "tactileact": {
        "state": "/observations/position",
        "action": "/goal_position",
        "images": "/observations/images",
    },
}
HDF5_SUFFIXES = (".hdf5", ".h5")


@dataclass
class HDF5ImportConfig:
    """Settings of `lvtg-import-hdf5`.

    Args:
        files: Episode files, or folders of `*.hdf5` / `*.h5` files (natural order: episode_2 before episode_10).
        dataset: Output dataset (`--dataset.repo_id`, `--dataset.root`, `--dataset.single_task`, ...).
        fps: Frame rate of the episodes (ACT/ALOHA record at 50 Hz).
        layout: Default mapping: "aloha" or "tactileact" (module docstring).
        mapping: HDF5 path -> feature key; when given, replaces the layout's mapping.
        cameras: Camera names to import from the layout's image group (None = all).
        tactile_cameras: HDF5 camera name -> LVTG camera name (e.g. `tactile_left`), layout mapping only.
        calibration: Finger calibrations; with `rectify` the raw finger frames are rectified with them.
        rectify: Rectify tactile frames with their calibration; False stores them as they are.
        push_to_hub: Push the dataset to the Hub after writing it.
        progress: Show a progress bar.
    """

    files: list[Path] = field(default_factory=list)
    dataset: ImportDatasetConfig = field(default_factory=ImportDatasetConfig)
    fps: int = 50
    layout: str = "aloha"
    mapping: dict[str, str] | None = None
    cameras: list[str] | None = None
    tactile_cameras: dict[str, str] = field(default_factory=dict)
    calibration: CalibrationPaths = field(default_factory=CalibrationPaths)
    rectify: bool = True
    push_to_hub: bool = False
    progress: bool = True

    def validate(self) -> None:
        """Check option values before any file is opened."""
        if not self.files:
            raise DataImportError("`files` is empty: pass --files='[episode_0.hdf5, ...]' or a folder")
        if self.layout not in LAYOUTS:
            raise DataImportError(f"`layout` must be one of {list(LAYOUTS)}, got {self.layout!r}")
        if self.fps <= 0:
            raise DataImportError(f"`fps` must be positive, got {self.fps}")
        self.dataset.validate()


@dataclass
class HDF5ImportResult:
    """What an import wrote."""

    root: Path
    num_episodes: int
    num_frames: int
    report: dict


def _natural_key(path: Path) -> list:
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r"(\d+)", path.name)]


def expand_files(paths: list[Path]) -> list[Path]:
    """Episode files; a folder expands to its HDF5 files in natural order."""
    out = []
    for path in map(Path, paths):
        if not path.exists():
            raise DataImportError(f"episode file {path} does not exist")
        if path.is_dir():
            files = sorted((p for p in path.iterdir() if p.suffix in HDF5_SUFFIXES), key=_natural_key)
            if not files:
                raise DataImportError(f"folder {path} holds no .hdf5/.h5 files")
            out.extend(files)
        else:
            out.append(path)
    return out


def layout_mapping(h5file, cfg: HDF5ImportConfig) -> dict[str, str]:
    """The mapping HDF5 path -> feature key of one file (explicit `mapping`, or the layout's defaults)."""
    if cfg.mapping is not None:
        return {("/" + p.lstrip("/")): key for p, key in cfg.mapping.items()}
    layout = LAYOUTS[cfg.layout]
    mapping = {layout["state"]: OBS_STATE, layout["action"]: ACTION}
    group = h5file.get(layout["images"])
    names = sorted(group.keys()) if group is not None else []
    if cfg.cameras is not None:
        names = list(cfg.cameras)
    for cam in names:
        mapping[f"{layout['images']}/{cam}"] = camera_key(cfg.tactile_cameras.get(cam, cam))
    return mapping


def _is_image_key(key: str) -> bool:
    return key.startswith(f"{OBS_IMAGES}.")


@dataclass
class _Episode:
    path: Path
    length: int
    mapping: dict[str, str]
    encoded: dict[str, bool]


def _inspect_episode(path: Path, cfg: HDF5ImportConfig) -> tuple[_Episode, dict[str, tuple]]:
    """Check one file (paths exist, equal lengths, supported dtypes) and return its per-frame shapes."""
    import h5py

    try:
        h5 = h5py.File(path, "r")
    except OSError as e:
        raise DataImportError(f"episode {path}: not a readable HDF5 file ({e})") from e
    with h5:
        mapping = layout_mapping(h5, cfg)
        keys = list(mapping.values())
        if len(set(keys)) != len(keys):
            raise DataImportError(f"episode {path}: two HDF5 paths map to the same feature: {mapping}")
        lengths, shapes, encoded = {}, {}, {}
        for hpath, key in mapping.items():
            ds = h5.get(hpath)
            if ds is None or not hasattr(ds, "shape"):
                raise DataImportError(f"episode {path}: HDF5 dataset {hpath!r} (for {key}) not found")
            lengths[hpath] = ds.shape[0] if ds.ndim else 0
            if _is_image_key(key):
                if ds.dtype != np.uint8:
                    raise DataImportError(f"episode {path}: image {hpath!r} is {ds.dtype}, expected uint8")
                # (T, L) rows can only be encoded images (ALOHA sets the file attribute `compress`).
                encoded[hpath] = ds.ndim == 2
                if encoded[hpath]:
                    first = decode_encoded_image(ds[0], f"episode {path}, {hpath!r} frame 0", rgb_order=True)
                    shapes[key] = first.shape
                elif ds.ndim == 3 or (ds.ndim == 4 and ds.shape[3] in (1, 3)):
                    shapes[key] = (ds.shape[1], ds.shape[2], 3)
                else:
                    raise DataImportError(
                        f"episode {path}: image {hpath!r} has shape {ds.shape}; expected (T, H, W, 3), (T, H, W) "
                        "or encoded rows (T, L)"
                    )
            else:
                if not np.issubdtype(ds.dtype, np.number) and ds.dtype != np.bool_:
                    raise DataImportError(f"episode {path}: {hpath!r} has non-numeric dtype {ds.dtype}")
                if ds.ndim not in (1, 2):
                    raise DataImportError(
                        f"episode {path}: {hpath!r} has shape {ds.shape}; only vectors (T, D) or (T,) map to "
                        f"{key} (images must map to {OBS_IMAGES}.<camera>)"
                    )
                shapes[key] = (ds.shape[1],) if ds.ndim == 2 else (1,)
                found = first_non_finite(ds[()])
                if found is not None:
                    raise DataImportError(
                        f"episode {path}: HDF5 dataset {hpath!r} ({key}) holds a non-finite value {found[1]} at "
                        f"index {list(found[0])}; states and actions must be finite"
                    )
        if len(set(lengths.values())) > 1:
            detail = ", ".join(f"{p}: {n}" for p, n in lengths.items())
            raise DataImportError(f"episode {path}: datasets have mismatched lengths ({detail})")
        length = next(iter(lengths.values()))
        if length == 0:
            raise DataImportError(f"episode {path}: the episode has no frames")
    return _Episode(path=path, length=length, mapping=mapping, encoded=encoded), shapes


def _frame_value(ds, t: int, key: str, encoded: bool, where: str) -> np.ndarray:
    if not _is_image_key(key):
        value = np.asarray(ds[t], dtype=np.float32)
        return value.reshape(-1)
    if encoded:
        return decode_encoded_image(ds[t], where, rgb_order=True)
    image = np.asarray(ds[t])
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    elif image.shape[2] == 1:
        image = np.repeat(image, 3, axis=2)
    return np.ascontiguousarray(image)


def import_hdf5(cfg: HDF5ImportConfig) -> HDF5ImportResult:
    """Import HDF5 episode files into a new `LeRobotDataset` (see the module docstring).

    Raises:
        DataImportError: A missing path, mismatched lengths, inconsistent features between episodes,
            bad dtypes or undecodable images; nothing is left in the output folder.
    """
    import h5py
    from tqdm import tqdm

    from lerobot_lvtg.tactile.calibration import CalibrationError
    from lerobot_lvtg.tactile.rectify import TactileRectifier

    cfg.validate()
    files = expand_files(cfg.files)
    calibrations = cfg.calibration.load()
    episodes, shapes = [], None
    for path in files:
        episode, ep_shapes = _inspect_episode(path, cfg)
        if shapes is None:
            shapes = ep_shapes
        elif ep_shapes != shapes:
            diff = {
                k: (shapes.get(k), ep_shapes.get(k))
                for k in set(shapes) | set(ep_shapes)
                if shapes.get(k) != ep_shapes.get(k)
            }
            raise DataImportError(
                f"episode {path}: features differ from episode {files[0]} (feature: first, this): {diff}"
            )
        episodes.append(episode)

    tactile_keys = [k for k in shapes if is_tactile_key(k)]
    rectifiers = {}
    for camera, calib in calibrations.items():
        key = camera_key(camera)
        if key not in shapes:
            raise DataImportError(
                f"`calibration.{camera}` is set but no HDF5 camera maps to {key}; features: {sorted(shapes)} "
                "(rename with --tactile_cameras)"
            )
        h, w = shapes[key][:2]
        try:
            if cfg.rectify:
                calib.check_frame_size(w, h)
                rectifiers[key] = TactileRectifier(calib)
                shapes[key] = (calib.roi_size[1], calib.roi_size[0], 3)
            elif (w, h) != tuple(calib.roi_size):
                raise CalibrationError(
                    f"frames are {w}x{h} but the calibration's rectified `roi_size` is "
                    f"{calib.roi_size[0]}x{calib.roi_size[1]} (set --rectify=true for raw frames)"
                )
        except CalibrationError as e:
            raise DataImportError(f"`calibration.{camera}` does not fit {key}: {e}") from e

    features = {}
    names_by_key = {}
    for key, shape in shapes.items():
        if _is_image_key(key):
            features[key] = image_feature(shape, video=cfg.dataset.video and key not in tactile_keys)
        else:
            names_by_key[key] = [f"{key.split('.')[-1]}_{i}" for i in range(shape[0])]
            features[key] = vector_feature(names_by_key[key])

    total = sum(e.length for e in episodes)
    bar = tqdm(total=total, desc="frames", unit="frame", disable=not cfg.progress)
    with StagedDataset(cfg.dataset, cfg.fps, features) as staged:
        for episode in episodes:
            with h5py.File(episode.path, "r") as h5:
                datasets = {hpath: h5[hpath] for hpath in episode.mapping}
                for t in range(episode.length):
                    frame = {}
                    for hpath, key in episode.mapping.items():
                        where = f"episode {episode.path}, {hpath!r} frame {t}"
                        value = _frame_value(
                            datasets[hpath], t, key, episode.encoded.get(hpath, False), where
                        )
                        if key in rectifiers:
                            value = rectifiers[key](value)
                        if value.shape != tuple(features[key]["shape"]):
                            raise DataImportError(
                                f"{where}: shape {value.shape}, expected {features[key]['shape']}"
                            )
                        frame[key] = value
                    staged.add_frame(frame)
                    bar.update(1)
            staged.save_episode()
        bar.close()
        report = {
            "importer": "lvtg-import-hdf5",
            "fps": cfg.fps,
            "layout": cfg.layout if cfg.mapping is None else "custom",
            "episodes": [
                {"episode_index": i, "file": str(e.path), "frames": e.length, "mapping": e.mapping}
                for i, e in enumerate(episodes)
            ],
            "calibrated": {k: {"rectified": cfg.rectify} for k in calibrations},
        }
        description = (
            f"Imported from {len(episodes)} ACT-style HDF5 episode file(s) with `lvtg-import-hdf5` (lerobot_lvtg, "
            f"layout `{report['layout']}`, {cfg.fps} fps). Tactile cameras ({', '.join(tactile_keys) or 'none'}) "
            "are stored losslessly (PNG); calibrations, if any, are in `meta/lvtg_calibration/`.\n\n"
            + "\n".join(f"- `{key}` <- `{hpath}`" for hpath, key in episodes[0].mapping.items())
        )
        root = staged.commit(calibrations, report, description)
    if cfg.push_to_hub:
        push_dataset(root, cfg.dataset, description)
    return HDF5ImportResult(root=root, num_episodes=len(episodes), num_frames=total, report=report)

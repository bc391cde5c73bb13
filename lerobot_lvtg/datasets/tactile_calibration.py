"""Tactile calibrations stored inside a LeRobot dataset, so the data says how its tactile frames were made.

Layout (next to LeRobot's own `meta/info.json`, so `push_to_hub` uploads it with the dataset)::

    <root>/meta/lvtg_calibration/index.json            {"version": 1, "cameras": {name: {file, content_hash,
                                                         representation}}}
    <root>/meta/lvtg_calibration/<camera>.json          a `TactileCalibration` file
    <root>/meta/lvtg_calibration/<camera>_reference.png its lossless no-contact reference

Camera names are the robot's camera names (`tactile_left`), i.e. the feature key without
`observation.images.`. The optional `representation` of a camera says what its frames in the dataset
are: "raw", "rectified" or "enhanced" (written by `lvtg-convert-dataset`, so nothing is enhanced twice).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.utils.io import write_json_atomic

CALIBRATION_DIR = "lvtg_calibration"
INDEX_FILE = "index.json"
INDEX_VERSION = 1
_CAMERA_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def dataset_calibration_dir(root: str | Path) -> Path:
    """`<root>/meta/lvtg_calibration`."""
    return Path(root) / "meta" / CALIBRATION_DIR


def _check_camera_name(name: str) -> None:
    if not isinstance(name, str) or not _CAMERA_NAME.match(name) or name in (".", "..") or name == "index":
        raise CalibrationError(
            f"camera name {name!r} must be a plain name of letters, digits, '_', '-', '.' (e.g. 'tactile_left')"
        )


REPRESENTATIONS = ("raw", "rectified", "enhanced")


def save_dataset_calibrations(
    root: str | Path,
    calibrations: dict[str, TactileCalibration],
    representations: dict[str, str] | None = None,
) -> Path:
    """Write one calibration file per tactile camera plus an index with their content hashes.

    Args:
        root: The dataset root (must contain `meta/`).
        calibrations: Per camera name.
        representations: Optional per camera name: what the stored frames are ("raw", "rectified",
            "enhanced").

    Cameras already stored and not in `calibrations` are kept. Every file is written atomically, the
    index last. Returns the calibration folder.
    """
    folder = dataset_calibration_dir(root)
    if not (Path(root) / "meta").is_dir():
        raise CalibrationError(f"{root} is not a LeRobot dataset root (no meta/ folder)")
    index_path = folder / INDEX_FILE
    index = {"version": INDEX_VERSION, "cameras": {}}
    if index_path.is_file():
        index["cameras"] = dict(_read_index(index_path)["cameras"])
    for name, calibration in calibrations.items():
        _check_camera_name(name)
        if not isinstance(calibration, TactileCalibration):
            raise CalibrationError(f"calibration of camera {name!r} must be a TactileCalibration")
        stored = calibration.replace(
            reference_file=f"{name}_reference.png" if calibration.reference is not None else ""
        )
        stored.save(folder / f"{name}.json")
        index["cameras"][name] = {"file": f"{name}.json", "content_hash": stored.content_hash()}
    for name, representation in (representations or {}).items():
        if name not in index["cameras"]:
            raise CalibrationError(f"representation given for camera {name!r} without a calibration")
        if representation not in REPRESENTATIONS:
            raise CalibrationError(
                f"representation of camera {name!r} must be one of {list(REPRESENTATIONS)}, got {representation!r}"
            )
        index["cameras"][name]["representation"] = representation
    write_json_atomic(index_path, index)
    return folder


def _read_index(index_path: Path) -> dict:
    try:
        index = json.loads(index_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CalibrationError(f"{index_path} is not valid JSON: {e}") from e
    if not isinstance(index, dict) or not isinstance(index.get("cameras"), dict):
        raise CalibrationError(f"{index_path}: `cameras` must be an object of camera name -> entry")
    if index.get("version") != INDEX_VERSION:
        raise CalibrationError(
            f"{index_path}: `version` must be {INDEX_VERSION}, got {index.get('version')!r}"
        )
    return index


def load_dataset_calibrations(root: str | Path) -> dict[str, TactileCalibration]:
    """All calibrations stored with the dataset at `root`, by camera name ({} when there are none).

    Raises:
        CalibrationError: The index or a calibration file is invalid, or a file's content hash differs
            from the one recorded in the index.
    """
    calibrations, errors = load_dataset_calibrations_by_camera(root)
    if errors:
        raise next(iter(errors.values()))
    return calibrations


def load_dataset_calibrations_by_camera(
    root: str | Path,
) -> tuple[dict[str, TactileCalibration], dict[str, CalibrationError]]:
    """The calibrations stored with the dataset that load, and the error of each camera whose one does not.

    One finger's bad file (edited, so its hash no longer matches) does not make the other finger's invalid.

    Raises:
        CalibrationError: The index itself is invalid (then no camera's calibration can be trusted).
    """
    folder = dataset_calibration_dir(root)
    index_path = folder / INDEX_FILE
    if not index_path.is_file():
        return {}, {}
    index = _read_index(index_path)
    calibrations, errors = {}, {}
    for name, entry in index["cameras"].items():
        _check_camera_name(name)
        try:
            if not isinstance(entry, dict) or not isinstance(entry.get("file"), str):
                raise CalibrationError(f"{index_path}: camera {name!r} entry needs a `file`")
            calibration = TactileCalibration.load(folder / Path(entry["file"]).name)
            if entry.get("content_hash") != calibration.content_hash():
                raise CalibrationError(
                    f"{index_path}: `content_hash` of camera {name!r} does not match {entry['file']}"
                )
        except CalibrationError as e:
            errors[name] = e
            continue
        calibrations[name] = calibration
    return calibrations, errors


def load_dataset_representations(root: str | Path) -> dict[str, str]:
    """What the stored frames of each calibrated camera are ("raw" | "rectified" | "enhanced"), where known."""
    index_path = dataset_calibration_dir(root) / INDEX_FILE
    if not index_path.is_file():
        return {}
    cameras = _read_index(index_path)["cameras"]
    return {
        name: e["representation"]
        for name, e in cameras.items()
        if isinstance(e, dict) and "representation" in e
    }

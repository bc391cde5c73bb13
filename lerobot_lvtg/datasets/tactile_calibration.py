"""Tactile calibrations stored inside a LeRobot dataset, so the data says how its tactile frames were made.

Layout (next to LeRobot's own `meta/info.json`, so `push_to_hub` uploads it with the dataset)::

    <root>/meta/lvtg_calibration/index.json            {"version": 1, "cameras": {name: {file, content_hash,
                                                         representation}}}
    <root>/meta/lvtg_calibration/<camera>.json          a `TactileCalibration` file
    <root>/meta/lvtg_calibration/<camera>_reference.png its lossless no-contact reference

    <root>/meta/lvtg_calibration/sessions.json         only when a resumed recording changed a calibration
                                                        (`lvtg-record --per_episode_calibration=true`):
                                                        {"version": 1, "sessions": [{first_episode,
                                                         cameras: {name: {file, content_hash}}}]}
    <root>/meta/lvtg_calibration/sessions/<camera>-<hash12>.json  (+ _reference.png) a later session's file

Episode e used, per camera, the calibration of the last session naming the camera whose `first_episode` <= e
(`load_episode_calibrations`). A camera with more than one calibration has no single transform, so
`load_dataset_calibrations` (the policy preprocessor, `lvtg-pretrain`, `lvtg-convert-dataset`) refuses it.

Camera names are the robot's camera names (`tactile_left`), i.e. the feature key without
`observation.images.`. The optional `representation` of a camera says what its frames in the dataset
are: "raw", "rectified" or "enhanced" (written by `lvtg-convert-dataset`, so nothing is enhanced twice).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.utils.io import write_json_atomic

CALIBRATION_DIR = "lvtg_calibration"
INDEX_FILE = "index.json"
INDEX_VERSION = 1
SESSIONS_FILE = "sessions.json"
SESSIONS_DIR = "sessions"
SESSIONS_VERSION = 1
# Fields compared when telling whether two calibrations are the same (the reference file name is not one).
CALIBRATION_FIELDS = ("camera_matrix", "dist_coeffs", "distortion_model", "image_size", "roi_corners",
                      "roi_size", "roi_warp", "alpha", "gain", "reference")  # fmt: skip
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


def stored_copy(calibration: TactileCalibration, stem: str) -> TactileCalibration:
    """The calibration as stored in a dataset under `<stem>.json` (its reference becomes `<stem>_reference.png`).

    Its `content_hash()` is the one the dataset records (the hash covers the reference file name).
    """
    return calibration.replace(
        reference_file=f"{stem}_reference.png" if calibration.reference is not None else ""
    )


def calibration_differences(old: TactileCalibration, new: TactileCalibration) -> list[str]:
    """What differs between two calibrations, one short phrase per field (`[]`: the same numbers and pixels)."""
    differences = []
    for name in CALIBRATION_FIELDS:
        a, b = getattr(old, name), getattr(new, name)
        if a is None or b is None:
            if (a is None) != (b is None):
                differences.append(f"{name} {'added' if a is None else 'removed'}")
            continue
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            differences.append(f"{name} shape {a.shape} -> {b.shape}")
        elif not np.array_equal(a, b):
            if name == "reference":
                mad = float(np.mean(np.abs(a.astype(np.float64) - b.astype(np.float64))))
                differences.append(f"reference pixels (mean absolute difference {mad:.2f} grey levels)")
            elif a.size == 1 or a.dtype.kind in "US":
                differences.append(f"{name} {a.tolist()!r} -> {b.tolist()!r}")
            else:
                differences.append(f"{name} (largest change {float(np.max(np.abs(a - b))):.4g})")
    return differences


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
        stored = stored_copy(calibration, name)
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
    for name, hashes in _session_hashes(root).items():
        if name in calibrations and len(set(hashes)) > 1:
            del calibrations[name]
            errors[name] = CalibrationError(
                f"{folder / SESSIONS_FILE}: camera {name!r} was recorded with {len(set(hashes))} calibrations "
                f"({_describe_sessions(hashes)}), so no single transform applies to all its frames; use "
                "`load_episode_calibrations(root)` per episode, or split the dataset by session"
            )
    return calibrations, errors


def _read_sessions(root: str | Path) -> list[dict]:
    """The sessions of `sessions.json`, in order ([] when the dataset has none)."""
    path = dataset_calibration_dir(root) / SESSIONS_FILE
    if not path.is_file():
        return []
    try:
        content = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CalibrationError(f"{path} is not valid JSON: {e}") from e
    if not isinstance(content, dict) or content.get("version") != SESSIONS_VERSION:
        raise CalibrationError(f"{path}: `version` must be {SESSIONS_VERSION}")
    sessions = content.get("sessions")
    if not isinstance(sessions, list) or not all(
        isinstance(s, dict) and isinstance(s.get("first_episode"), int) and isinstance(s.get("cameras"), dict)
        for s in sessions
    ):
        raise CalibrationError(f"{path}: `sessions` must be a list of {{first_episode, cameras}}")
    return sessions


def _total_episodes(root: str | Path) -> int:
    return int(json.loads((Path(root) / "meta" / "info.json").read_text())["total_episodes"])


def _session_hashes(root: str | Path) -> dict[str, list[str]]:
    """Per camera, the content hash of the calibration each episode used (cameras of `sessions.json` only)."""
    sessions = _read_sessions(root)
    if not sessions:
        return {}
    return {
        name: [entry["content_hash"] for entry in entries]
        for name, entries in _episode_entries(sessions, _total_episodes(root)).items()
    }


def _episode_entries(sessions: list[dict], total_episodes: int) -> dict[str, list[dict]]:
    """Per camera, the `{file, content_hash}` entry of each episode: that of the last session naming the
    camera whose `first_episode` <= the episode."""
    names = {name for s in sessions for name in s["cameras"]}
    entries: dict[str, list[dict]] = {}
    for name in sorted(names):
        for episode in range(total_episodes):
            naming = [s for s in sessions if s["first_episode"] <= episode and name in s["cameras"]]
            if naming:
                entries.setdefault(name, []).append(naming[-1]["cameras"][name])
    return entries


def _describe_sessions(hashes: list[str]) -> str:
    """`episodes 0-4: 1a2b3c4d5e6f, episodes 5-6: ...` from one hash per episode."""
    runs, start = [], 0
    for e in range(1, len(hashes) + 1):
        if e == len(hashes) or hashes[e] != hashes[start]:
            span = f"episode {start}" if e - 1 == start else f"episodes {start}-{e - 1}"
            runs.append(f"{span}: {hashes[start][:12]}")
            start = e
    return ", ".join(runs)


def save_session_calibrations(
    root: str | Path, first_episode: int, calibrations: dict[str, TactileCalibration]
) -> Path:
    """Record that episodes from `first_episode` on use `calibrations` (per camera), in `sessions.json`.

    The first session (the calibrations of `index.json`, from episode 0) is added when the file does not
    exist yet. New calibration files go to `sessions/<camera>-<hash12>.json`; `index.json` is unchanged.
    Returns the sessions file.
    """
    folder = dataset_calibration_dir(root)
    path = folder / SESSIONS_FILE
    sessions = _read_sessions(root)
    if not sessions:
        index = _read_index(folder / INDEX_FILE)["cameras"]
        first = {n: {"file": e["file"], "content_hash": e["content_hash"]} for n, e in index.items()}
        sessions = [{"first_episode": 0, "cameras": first}]
    cameras = {}
    for name, calibration in calibrations.items():
        _check_camera_name(name)
        known = {e["content_hash"]: e["file"] for s in sessions for n, e in s["cameras"].items() if n == name}
        for content_hash, file in known.items():
            if content_hash == stored_copy(calibration, Path(file).stem).content_hash():
                cameras[name] = {"file": file, "content_hash": content_hash}
                break
        else:
            stem = f"{name}-{calibration.content_hash()[:12]}"
            stored = stored_copy(calibration, stem)
            stored.save(folder / SESSIONS_DIR / f"{stem}.json")
            cameras[name] = {"file": f"{SESSIONS_DIR}/{stem}.json", "content_hash": stored.content_hash()}
    sessions.append({"first_episode": int(first_episode), "cameras": cameras})
    write_json_atomic(path, {"version": SESSIONS_VERSION, "sessions": sessions})
    return path


def load_episode_calibrations(root: str | Path) -> dict[str, list[TactileCalibration]]:
    """Per camera, the calibration each episode was recorded with (index = episode index).

    Datasets without `sessions.json` used one calibration per camera throughout. Each file is validated and
    its hash checked against the one recorded for it.
    """
    folder = dataset_calibration_dir(root)
    total = _total_episodes(root)
    sessions = _read_sessions(root)
    if not sessions:
        return {name: [cal] * total for name, cal in load_dataset_calibrations(root).items()}
    loaded: dict[str, TactileCalibration] = {}
    result: dict[str, list[TactileCalibration]] = {}
    for name, entries in _episode_entries(sessions, total).items():
        for entry in entries:
            if entry["file"] not in loaded:
                calibration = TactileCalibration.load(folder / entry["file"])
                if calibration.content_hash() != entry.get("content_hash"):
                    raise CalibrationError(
                        f"{folder / SESSIONS_FILE}: `content_hash` of camera {name!r} does not match {entry['file']}"
                    )
                loaded[entry["file"]] = calibration
            result.setdefault(name, []).append(loaded[entry["file"]])
    return result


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

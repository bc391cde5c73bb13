"""Convert a LeRobot v3 dataset's tactile frames (raw or rectified) into enhanced frames, losslessly.

Everything except the tactile columns is copied byte for byte (videos, other columns, tasks, episode
metadata); the tactile PNGs in the data parquet files are decoded, rectified if they are raw, enhanced
with the finger's calibration, and re-encoded as PNG (lossless). Tactile stored as video is decoded
with LeRobot's own reader and becomes a lossless image feature (its video files and per-episode video
columns are dropped). The tactile per-episode statistics and
`meta/stats.json` entries are recomputed the way LeRobot computes image statistics
(`lerobot.datasets.compute_stats`: sampled frames, per channel, divided by 255), `meta/info.json` gets
the new shape, and the calibrations are stored with the new dataset marked "enhanced", so a second
conversion (double enhancement) is refused. The new dataset is written to a temporary folder beside the
output and renamed into place at the end, so an interrupted conversion leaves nothing half-written.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from lerobot.datasets.compute_stats import (
    aggregate_stats,
    auto_downsample_height_width,
    get_feature_stats,
    sample_indices,
)
from lerobot.datasets.io_utils import write_stats
from tqdm import tqdm

from lerobot_lvtg.constants import camera_key
from lerobot_lvtg.datasets.tactile_calibration import (
    CALIBRATION_DIR,
    load_dataset_calibrations,
    load_dataset_representations,
    save_dataset_calibrations,
)
from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.tactile.enhance import TactileEnhancer
from lerobot_lvtg.tactile.rectify import TactileRectifier
from lerobot_lvtg.utils.errors import OutputExistsError
from lerobot_lvtg.utils.io import StagedDir

logger = logging.getLogger(__name__)
# LeRobot's default image-stat quantiles (the stats columns already in the episode metadata say which).


class _FingerTransform:
    """Decode -> (rectify) -> enhance -> encode for one tactile key."""

    def __init__(self, key: str, calibration: TactileCalibration, rectify: bool):
        self.key = key
        self.rectifier = TactileRectifier(calibration) if rectify else None
        self.enhancer = TactileEnhancer(calibration.require_reference(), calibration.alpha, calibration.gain)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """RGB uint8 stored frame -> enhanced uint8 frame."""
        if self.rectifier is not None:
            frame = self.rectifier(frame)
        return self.enhancer(frame)

    def from_png(self, png: bytes) -> np.ndarray:
        bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise CalibrationError(f"{self.key}: a stored frame is not a decodable image")
        return self(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def _encode_png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError("PNG encoding failed")
    return buf.tobytes()


def _image_stats(frames: list[np.ndarray], quantiles: list[float]) -> dict[str, np.ndarray]:
    """LeRobot's per-episode image statistics (`compute_stats.compute_episode_stats`): sampled frames,
    channel-first and downsampled by `auto_downsample_height_width` (as `frames` already are), / 255."""
    chw = np.stack([frames[i] for i in sample_indices(len(frames))])  # (N, 3, h, w)
    stats = get_feature_stats(chw, axis=(0, 2, 3), keepdims=True, quantile_list=quantiles)
    return {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in stats.items()}


def _resolve_keys(
    info: dict, calibrations: dict[str, TactileCalibration], representations: dict[str, str], input_kind: str
) -> dict[str, tuple[str, TactileCalibration]]:
    features = info["features"]
    resolved = {}
    for camera, calibration in calibrations.items():
        key = camera_key(camera)
        if key not in features:
            raise CalibrationError(
                f"calibration for camera {camera!r} but the dataset has no feature {key!r}"
            )
        feature = features[key]
        if feature["dtype"] not in ("image", "video"):
            raise CalibrationError(f"{key} is a {feature['dtype']!r} feature, not a tactile image stream")
        if feature["dtype"] == "video":
            logger.warning(
                f"{key} is stored as (lossy) video; its decoded frames are enhanced and stored losslessly "
                "as images from now on, but the contact detail the codec removed cannot come back"
            )
        if representations.get(camera) == "enhanced":
            raise CalibrationError(
                f"{key} is already enhanced (meta/{CALIBRATION_DIR}); refusing to enhance twice"
            )
        h, w = feature["shape"][:2]
        expected = calibration.image_size if input_kind == "raw" else calibration.roi_size
        field_name = "image_size" if input_kind == "raw" else "roi_size"
        if (w, h) != tuple(expected):
            raise CalibrationError(
                f"{key} frames are {w}x{h} but the calibration's `{field_name}` is {expected[0]}x{expected[1]} "
                f"(input={input_kind!r})"
            )
        calibration.require_reference()
        resolved[key] = (camera, calibration)
    return resolved


def convert_dataset(
    src_root: str | Path,
    dst_root: str | Path,
    calibrations: dict[str, TactileCalibration] | None = None,
    input_kind: str = "rectified",
    show_progress: bool = True,
) -> Path:
    """Write a copy of the dataset at `src_root` to `dst_root` with enhanced tactile frames.

    Args:
        src_root: Root of a LeRobot v3 dataset.
        dst_root: Root of the new dataset; must not exist.
        calibrations: Per camera name (`tactile_left`); default: the calibrations stored in the dataset.
        input_kind: "rectified" (frames already rectified, `roi_size`) or "raw" (`image_size`).
        show_progress: Show a tqdm progress bar over frames.

    Returns:
        `dst_root`.

    Raises:
        CalibrationError: No calibrations, a camera missing from the dataset, frames of the wrong size,
            or tactile frames that are already enhanced.
        FileExistsError: `dst_root` exists.
    """
    src_root, dst_root = Path(src_root), Path(dst_root)
    if input_kind not in ("raw", "rectified"):
        raise CalibrationError(f"`input` must be 'raw' or 'rectified', got {input_kind!r}")
    info_path = src_root / "meta" / "info.json"
    if not info_path.is_file():
        raise CalibrationError(f"{src_root} is not a LeRobot dataset (no meta/info.json)")
    if dst_root.exists():
        raise OutputExistsError(f"output dataset {dst_root} already exists")
    info = json.loads(info_path.read_text())
    if calibrations is None:
        calibrations = load_dataset_calibrations(src_root)
    if not calibrations:
        raise CalibrationError(
            f"no tactile calibrations given and none stored in {src_root}/meta/{CALIBRATION_DIR}"
        )
    representations = load_dataset_representations(src_root)
    resolved = _resolve_keys(info, calibrations, representations, input_kind)
    transforms = {key: _FingerTransform(key, cal, input_kind == "raw") for key, (_, cal) in resolved.items()}

    video_keys = [key for key in resolved if info["features"][key]["dtype"] == "video"]
    decoder = None
    if video_keys:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        decoder = LeRobotDataset(repo_id=f"local/{src_root.name}", root=src_root)

    def ignore(folder: str, names: list[str]) -> list[str]:
        skipped = [CALIBRATION_DIR] if CALIBRATION_DIR in names else []
        if Path(folder) == src_root / "videos":
            skipped += [name for name in names if name in video_keys]
        return skipped

    with StagedDir(dst_root, create=False) as stage:
        tmp_root = stage.path
        shutil.copytree(src_root, tmp_root, ignore=ignore)
        per_episode = _convert_data_files(
            tmp_root, transforms, video_keys, decoder, info["total_frames"], show_progress
        )
        _update_episode_metadata(tmp_root, per_episode, video_keys)
        for key, (_, cal) in resolved.items():
            feature = info["features"][key]
            feature.update(dtype="image", shape=[cal.roi_size[1], cal.roi_size[0], 3])
            feature.pop("info", None)  # video codec details no longer apply
        (tmp_root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        # Keep the source's calibrations (other cameras too), marking the converted ones as enhanced.
        stored = load_dataset_calibrations(src_root)
        stored.update(dict(resolved.values()))
        marks = {**representations, **{camera: "enhanced" for camera, _ in resolved.values()}}
        save_dataset_calibrations(tmp_root, stored, representations=marks)
        stage.commit()
    logger.info(f"wrote {dst_root} with enhanced {sorted(resolved)}")
    return dst_root


def _image_struct(values: list[dict]) -> pa.Array:
    return pa.array(values, pa.struct([("bytes", pa.binary()), ("path", pa.string())]))


def _mark_image_columns(table: pa.Table, keys: list[str]) -> pa.Table:
    """Declare new image columns in the Hugging Face `datasets` schema metadata of a parquet table."""
    metadata = dict(table.schema.metadata or {})
    try:
        hf = json.loads(metadata[b"huggingface"])
        for key in keys:
            hf["info"]["features"][key] = {"_type": "Image"}
        metadata[b"huggingface"] = json.dumps(hf).encode()
    except (KeyError, TypeError, json.JSONDecodeError):
        return table  # no HF metadata: LeRobot passes the features explicitly when loading anyway
    return table.replace_schema_metadata(metadata)


def _convert_data_files(
    root: Path,
    transforms: dict[str, _FingerTransform],
    video_keys: list[str],
    decoder,
    total_frames: int,
    show_progress: bool,
) -> dict[str, dict[int, list[np.ndarray]]]:
    """Rewrite (image keys) or add (video keys) the tactile columns of every data parquet in the copy.

    Returns the downsampled enhanced frames per key and episode, for the statistics.
    """
    per_episode: dict[str, dict[int, list[np.ndarray]]] = {key: {} for key in transforms}
    files = sorted((root / "data").glob("*/*.parquet"))
    with tqdm(
        total=total_frames, desc="enhancing tactile frames", unit="frame", disable=not show_progress
    ) as bar:
        for path in files:
            table = pq.read_table(path)
            episodes = table.column("episode_index").to_pylist()
            indices = table.column("index").to_pylist()
            columns: dict[str, list[dict]] = {key: [] for key in transforms}
            for row in range(table.num_rows):
                item = decoder[indices[row]] if decoder is not None else None
                for key, transform in transforms.items():
                    if key in video_keys:
                        stored = (item[key].permute(1, 2, 0) * 255).round().byte().numpy()
                        enhanced, stored_path = transform(stored), None
                    else:
                        cell = table.column(key)[row].as_py()
                        enhanced, stored_path = transform.from_png(cell["bytes"]), cell.get("path")
                    per_episode[key].setdefault(episodes[row], []).append(
                        auto_downsample_height_width(enhanced.transpose(2, 0, 1))
                    )
                    columns[key].append({"bytes": _encode_png(enhanced), "path": stored_path})
                bar.update(1)
            for key, values in columns.items():
                if key in video_keys:
                    table = table.append_column(key, _image_struct(values))
                else:
                    index = table.schema.get_field_index(key)
                    field = table.schema.field(index)
                    table = table.set_column(index, field, pa.array(values, field.type))
            table = _mark_image_columns(table, video_keys)
            pq.write_table(table, path, compression="snappy")
    return per_episode


def _update_episode_metadata(
    root: Path, per_episode: dict[str, dict[int, list[np.ndarray]]], video_keys: list[str]
) -> None:
    """Recompute tactile stats in the episode metadata parquet files and in meta/stats.json; drop the
    per-episode video columns of tactile keys that were stored as video."""
    episode_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    all_stats: dict[str, list[dict]] = {key: [] for key in per_episode}
    for path in episode_files:
        table = pq.read_table(path)
        stale = [n for n in table.schema.names if any(n.startswith(f"videos/{key}/") for key in video_keys)]
        table = table.drop_columns(stale)
        episodes = table.column("episode_index").to_pylist()
        for key, frames_by_episode in per_episode.items():
            prefix = f"stats/{key}/"
            names = [n[len(prefix) :] for n in table.schema.names if n.startswith(prefix)]
            quantiles = sorted(float(f"0.{n[1:]}") for n in names if n.startswith("q") and n[1:].isdigit())
            columns: dict[str, list] = {name: [] for name in names}
            for episode in episodes:
                stats = _image_stats(frames_by_episode[episode], quantiles)
                all_stats[key].append({key: stats})
                for name in names:
                    columns[name].append(np.asarray(stats[name]).tolist())
            for name, values in columns.items():
                index = table.schema.get_field_index(prefix + name)
                field = table.schema.field(index)
                table = table.set_column(index, field, pa.array(values, field.type))
        pq.write_table(table, path, compression="snappy")
    stats_path = root / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    for key, episode_stats in all_stats.items():
        stats[key] = aggregate_stats(episode_stats)[key]
    write_stats(stats, root)

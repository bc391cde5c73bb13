"""Bring a LeRobot v3 dataset whose recording was killed back to its last completed episode, before resuming.

LeRobot's writer keeps the data and episode-metadata parquet files open across episodes (their footer is
written when they close) and buffers episode metadata, so a recording killed by a crash, a cable or
SIGKILL can leave files LeRobot cannot read. `lvtg-record` therefore closes both after every saved
episode (`make_episode_durable`); what a kill can still leave behind is the episode in progress:

* its staged frames under `images/<key>/episode-<i>/` (LeRobot's video encoder would encode stale ones),
* a temporary `tmp*/` video folder of LeRobot's encoder in the dataset root,
* when killed while saving: an unreadable or unreferenced data / video / episode-metadata file, and
  `info.json` / `stats.json` already counting it.

`recover_interrupted_recording` removes exactly those and recomputes `info.json`'s totals and
`stats.json` from the episodes whose metadata is complete; anything else that does not add up is refused
with an error naming the file, and nothing is removed then.
"""

from __future__ import annotations

import json
import logging
import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from lerobot.datasets.compute_stats import aggregate_stats
from lerobot.datasets.io_utils import write_stats
from lerobot.utils.utils import unflatten_dict

from lerobot_lvtg.utils.errors import UsageError
from lerobot_lvtg.utils.io import write_json_atomic

logger = logging.getLogger(__name__)

_FILE = re.compile(r"chunk-(\d+)/file-(\d+)\.(parquet|mp4)$")
_EPISODE_DIR = re.compile(r"^episode-(\d+)$")


def _file_index(path: Path, base: Path) -> tuple[int, int] | None:
    m = _FILE.search(path.relative_to(base).as_posix())
    return (int(m.group(1)), int(m.group(2))) if m else None


def _readable_parquet(path: Path) -> pa.Table | None:
    try:
        return pq.read_table(path)
    except (pa.ArrowInvalid, OSError):
        return None


def make_episode_durable(dataset) -> None:
    """Close the data and episode-metadata parquet files after `save_episode`; the next episode opens new ones.

    The next episode then starts new data, video and metadata files exactly as LeRobot does for a resumed
    dataset, so a kill can only lose the episode in progress. With batched video encoding this happens once
    a batch is encoded (the episodes of a batch have no video until then).
    """
    from lerobot.datasets.io_utils import load_episodes

    writer = dataset.writer
    if writer is None or getattr(writer, "_episodes_since_last_encoding", 0) > 0:
        return
    writer.close_writer()
    dataset.meta._close_writer()
    writer._latest_episode = None
    dataset.meta.latest_episode = None
    dataset.meta.episodes = load_episodes(dataset.root)


def recover_interrupted_recording(root: str | Path) -> list[str]:
    """Remove what an interrupted episode left in the dataset at `root`; returns what was removed (for logs).

    Raises:
        UsageError: `root` is not a LeRobot dataset, or a completed episode's files are damaged (named).
    """
    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise UsageError(
            f"`dataset.root`: {root} is not a LeRobot dataset (no meta/info.json): nothing to resume"
        )
    info = json.loads(info_path.read_text())
    removed: list[str] = []

    # Episode metadata: one unreadable file, the last, is the metadata being written when the kill came.
    meta_dir = root / "meta" / "episodes"
    meta_files = sorted(
        (p for p in meta_dir.glob("chunk-*/file-*.parquet")), key=lambda p: _file_index(p, meta_dir)
    )
    tables = []
    for i, path in enumerate(meta_files):
        table = _readable_parquet(path)
        if table is None and i < len(meta_files) - 1:
            raise UsageError(
                f"{path} is damaged and is not the last episode file: the dataset needs repair by hand"
            )
        if table is None:
            removed.append(str(path.relative_to(root)))
            path.unlink()
        else:
            tables.append(table)
    episodes = pa.concat_tables(tables, promote_options="default").to_pylist() if tables else []
    for i, episode in enumerate(episodes):
        if episode["episode_index"] != i:
            raise UsageError(
                f"{meta_dir}: episode {i} is missing (found {episode['episode_index']} in its place)"
            )

    # Data and video files: every completed episode's must be readable; files no episode refers to are removed.
    frames_per_file: dict[tuple[int, int], int] = {}
    for episode in episodes:
        key = (episode["data/chunk_index"], episode["data/file_index"])
        frames_per_file[key] = frames_per_file.get(key, 0) + episode["length"]
    data_dir = root / "data"
    for path in sorted(data_dir.glob("chunk-*/file-*.parquet")):
        key = _file_index(path, data_dir)
        if key not in frames_per_file:
            removed.append(str(path.relative_to(root)))
            path.unlink()
            continue
        try:
            rows = pq.read_metadata(path).num_rows
        except (pa.ArrowInvalid, OSError) as e:
            raise UsageError(f"{path} (completed episodes' data) cannot be read: {e}") from e
        if rows != frames_per_file[key]:
            raise UsageError(f"{path} has {rows} frames, its episodes {frames_per_file[key]}")
    video_keys = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    for video_key in video_keys:
        used = {(e[f"videos/{video_key}/chunk_index"], e[f"videos/{video_key}/file_index"]) for e in episodes}
        video_dir = root / "videos" / video_key
        for path in sorted(video_dir.glob("chunk-*/file-*.mp4")):
            if _file_index(path, video_dir) not in used:
                removed.append(str(path.relative_to(root)))
                path.unlink()

    # Staged frames of episodes that were never saved, and the encoder's temporary folders.
    for key_dir in sorted((root / "images").glob("*")):
        for episode_dir in sorted(key_dir.glob("episode-*")):
            m = _EPISODE_DIR.match(episode_dir.name)
            if m and int(m.group(1)) >= len(episodes):
                removed.append(
                    f"{episode_dir.relative_to(root)}/ ({sum(1 for _ in episode_dir.iterdir())} frames)"
                )
                shutil.rmtree(episode_dir)
    for tmp in sorted(root.glob("tmp*")):
        if tmp.is_dir() and all(p.suffix == ".mp4" for p in tmp.iterdir()):
            removed.append(f"{tmp.relative_to(root)}/")
            shutil.rmtree(tmp)

    total_frames = sum(e["length"] for e in episodes)
    if (info["total_episodes"], info["total_frames"]) != (len(episodes), total_frames):
        removed.append(
            f"meta/info.json totals {info['total_episodes']} episodes / {info['total_frames']} frames -> "
            f"{len(episodes)} / {total_frames}"
        )
        info.update(
            total_episodes=len(episodes), total_frames=total_frames, splits={"train": f"0:{len(episodes)}"}
        )
        write_json_atomic(info_path, info)
        per_episode = [
            unflatten_dict(
                {k.removeprefix("stats/"): np.array(v) for k, v in e.items() if k.startswith("stats/")}
            )
            for e in episodes
        ]
        if per_episode:
            write_stats(aggregate_stats(per_episode), root)
        else:
            (root / "meta" / "stats.json").unlink(missing_ok=True)
    if removed:
        logger.warning(f"{root}: removed what the interrupted recording left: " + "; ".join(removed))
    return removed

"""ROS bag -> `LeRobotDataset`, without a ROS installation (the pure-Python `rosbags` reader).

Each bag (a ROS 1 `.bag` file or a ROS 2 bag folder) becomes one episode, or one per segment when a
stream has a gap longer than the tolerance. All streams are resampled on one clock at `fps`
(`resample.sync_streams`), using the message header stamps (capture time) by default; a stream without
header stamps (zero stamps, `Float64MultiArray`) falls back to the bag's receive time, and the report
says so.

Two passes over each bag: the first deserialises every message of the selected topics to collect the
timestamps and the first frame of each stream (for the feature shapes); the second decodes only the
messages chosen by the resampling, holds each one until the last grid frame that uses it has been
written, and streams frames into LeRobot's writer, so memory stays at a few frames per stream.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT, camera_key
from lerobot_lvtg.data_import.decode import decode_compressed_image, decode_raw_image
from lerobot_lvtg.data_import.errors import DataImportError
from lerobot_lvtg.data_import.resample import NS_PER_S, SYNC_MODES, SyncResult, sync_streams
from lerobot_lvtg.data_import.writer import (
    CalibrationPaths,
    ImportDatasetConfig,
    StagedDataset,
    image_feature,
    push_dataset,
    vector_feature,
)
from lerobot_lvtg.utils.errors import UsageError
from lerobot_lvtg.utils.values import first_non_finite

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
VECTOR_TYPES = (
    "sensor_msgs/msg/JointState",
    "std_msgs/msg/Float64MultiArray",
    "std_msgs/msg/Float32MultiArray",
)
JOINT_FIELDS = ("position", "velocity", "effort")
TIMESTAMP_SOURCES = ("header", "receive")
GAP_POLICIES = ("split", "error")


@dataclass
class TopicsConfig:
    """Which topic feeds which dataset feature (leave a field unset to skip that stream).

    Args:
        rgb: `sensor_msgs/Image` or `CompressedImage` topic of the main RGB camera.
        rgb_name: Camera name of `rgb` in the dataset (`observation.images.<rgb_name>`).
        cameras: More RGB cameras, camera name -> topic.
        tactile_left: Image topic of the left LVTG finger (stored losslessly as `observation.images.tactile_left`).
        tactile_right: Image topic of the right finger.
        state: `JointState` (or `Float64MultiArray`) topic of the measured joints -> `observation.state`.
        action: `JointState` (or `Float64MultiArray`) topic of the commanded joints -> `action`.
    """

    rgb: str | None = None
    rgb_name: str = "front"
    cameras: dict[str, str] = field(default_factory=dict)
    tactile_left: str | None = None
    tactile_right: str | None = None
    state: str | None = None
    action: str | None = None


@dataclass
class RosbagImportConfig:
    """Settings of `lvtg-import-rosbag`.

    Args:
        bags: ROS 1 `.bag` files, ROS 2 bag folders, or folders holding `.bag` files (one episode per bag).
        topics: Topic of each stream.
        dataset: Output dataset (`--dataset.repo_id`, `--dataset.root`, `--dataset.single_task`, ...).
        fps: Frame rate of the common clock.
        sync: "nearest" (default: the message closest to each grid time, so RGB and tactile frames are
            paired within half a frame period, which is what timestamp-matched contrastive pairs need) or
            "nearest_older" (the latest message at or before each grid time: causal, like reading the
            latest frame live, at the price of offsets up to a whole period).
        tolerance_s: Largest accepted |offset| between a grid time and the message used for it; frames
            beyond it are refused. None = one frame period (1 / fps).
        timestamps: "header" (message header stamp, i.e. capture time; default) or "receive" (bag time).
        state_field: JointState field used for the state: position, velocity or effort.
        action_field: JointState field used for the action.
        state_joints: Joint names (and order) of the state; None = all joints of the first message.
        action_joints: Joint names (and order) of the action.
        on_gap: "split" (refused frames end an episode; the next accepted frame starts a new one) or
            "error" (refuse the bag).
        min_episode_frames: Segments shorter than this are dropped (and reported).
        calibration: Finger calibrations; with `rectify` the raw finger frames are rectified with them.
        rectify: Rectify tactile frames with their calibration (raw -> patch). False: the frames are
            already rectified and the calibration is only stored with the dataset.
        push_to_hub: Push the dataset to the Hub after writing it.
        progress: Show a progress bar.
    """

    bags: list[Path] = field(default_factory=list)
    topics: TopicsConfig = field(default_factory=TopicsConfig)
    dataset: ImportDatasetConfig = field(default_factory=ImportDatasetConfig)
    fps: int = 30
    sync: str = "nearest"
    tolerance_s: float | None = None
    timestamps: str = "header"
    state_field: str = "position"
    action_field: str = "position"
    state_joints: list[str] | None = None
    action_joints: list[str] | None = None
    on_gap: str = "split"
    min_episode_frames: int = 1
    calibration: CalibrationPaths = field(default_factory=CalibrationPaths)
    rectify: bool = True
    push_to_hub: bool = False
    progress: bool = True

    def validate(self) -> None:
        """Check option values before any bag is opened."""
        if not self.bags:
            raise DataImportError("`bags` is empty: pass --bags='[a.bag, b.bag]' or a folder")
        for name, value, allowed in (
            ("sync", self.sync, SYNC_MODES),
            ("timestamps", self.timestamps, TIMESTAMP_SOURCES),
            ("state_field", self.state_field, JOINT_FIELDS),
            ("action_field", self.action_field, JOINT_FIELDS),
            ("on_gap", self.on_gap, GAP_POLICIES),
        ):
            if value not in allowed:
                raise DataImportError(f"`{name}` must be one of {list(allowed)}, got {value!r}")
        if self.fps <= 0:
            raise DataImportError(f"`fps` must be positive, got {self.fps}")
        if self.min_episode_frames < 1:
            raise DataImportError(f"`min_episode_frames` must be >= 1, got {self.min_episode_frames}")
        for camera in (TACTILE_LEFT, TACTILE_RIGHT):
            if getattr(self.calibration, camera) is not None and getattr(self.topics, camera) is None:
                raise DataImportError(f"`calibration.{camera}` is set but `topics.{camera}` is not")
        self.dataset.validate()


@dataclass
class _Stream:
    """One input stream: a topic decoded into one dataset feature."""

    key: str
    topic: str
    kind: str  # "image" | "vector"
    tactile: bool = False
    joint_field: str = "position"
    joints: list[str] | None = None
    rectifier: object | None = None
    calibration: object | None = None
    msgtype: str = ""
    shape: tuple[int, ...] = ()


@dataclass
class ImportResult:
    """What an import wrote: the dataset root, counts and the report stored in `meta/lvtg_import.json`."""

    root: Path
    num_episodes: int
    num_frames: int
    report: dict


def expand_bags(paths: list[Path]) -> list[Path]:
    """ROS 1 bag files and ROS 2 bag folders; a folder of `.bag` files expands to them (sorted)."""
    out = []
    for path in map(Path, paths):
        if not path.exists():
            raise DataImportError(f"bag {path} does not exist")
        if path.is_dir() and not (path / "metadata.yaml").is_file():
            bags = sorted(path.glob("*.bag"))
            if not bags:
                raise DataImportError(f"folder {path} holds no .bag files and is not a ROS 2 bag")
            out.extend(bags)
        else:
            out.append(path)
    return out


def _build_streams(cfg: RosbagImportConfig, calibrations: dict) -> list[_Stream]:
    from lerobot_lvtg.tactile.rectify import TactileRectifier

    topics = cfg.topics
    streams = []
    rgb = ({topics.rgb_name: topics.rgb} if topics.rgb else {}) | dict(topics.cameras)
    for name, topic in rgb.items():
        streams.append(_Stream(key=camera_key(name), topic=topic, kind="image"))
    for camera in (TACTILE_LEFT, TACTILE_RIGHT):
        topic = getattr(topics, camera)
        if topic:
            calib = calibrations.get(camera)
            rectifier = TactileRectifier(calib) if calib is not None and cfg.rectify else None
            streams.append(
                _Stream(
                    key=camera_key(camera),
                    topic=topic,
                    kind="image",
                    tactile=True,
                    rectifier=rectifier,
                    calibration=calib,
                )
            )
    if topics.state:
        streams.append(
            _Stream(OBS_STATE, topics.state, "vector", joint_field=cfg.state_field, joints=cfg.state_joints)
        )
    if topics.action:
        streams.append(
            _Stream(ACTION, topics.action, "vector", joint_field=cfg.action_field, joints=cfg.action_joints)
        )
    if not streams:
        raise DataImportError("no topics given: set at least one of --topics.rgb/tactile_left/.../action")
    keys = [s.key for s in streams]
    if len(set(keys)) != len(keys):
        raise DataImportError(f"two topics map to the same feature: {keys}")
    return streams


def _header_stamp_ns(msg) -> int:
    header = getattr(msg, "header", None)
    if header is None:
        return 0
    return int(header.stamp.sec) * NS_PER_S + int(header.stamp.nanosec)


def _decode(stream: _Stream, msg, where: str) -> np.ndarray:
    """One message of a stream as the array stored in the dataset (vectors: checked to be finite)."""
    if stream.kind != "image":
        values = _decode_vector(stream, msg, where)
        found = first_non_finite(values)
        if found is not None:
            name = stream.joint_field if stream.msgtype == "sensor_msgs/msg/JointState" else "data"
            raise DataImportError(
                f"{where} ({stream.key}): `{name}` holds a non-finite value {found[1]} at index "
                f"{list(found[0])}; states and actions must be finite"
            )
        return values
    return _decode_image(stream, msg, where)


def _decode_image(stream: _Stream, msg, where: str) -> np.ndarray:
    if stream.msgtype == "sensor_msgs/msg/CompressedImage":
        image = decode_compressed_image(msg, where)
    else:
        image = decode_raw_image(msg, where)
    if stream.rectifier is not None:
        from lerobot_lvtg.tactile.calibration import CalibrationError

        try:
            image = stream.rectifier(image)
        except CalibrationError as e:
            raise DataImportError(
                f"{where}: cannot rectify with `calibration.{stream.key.split('.')[-1]}`: {e}"
            ) from e
    return image


def _decode_vector(stream: _Stream, msg, where: str) -> np.ndarray:
    if stream.msgtype == "sensor_msgs/msg/JointState":
        values = np.asarray(getattr(msg, stream.joint_field), dtype=np.float64)
        names = list(msg.name)
        if stream.joints is None:
            if values.size == 0:
                raise DataImportError(f"{where}: JointState field `{stream.joint_field}` is empty")
            return values.astype(np.float32)
        if len(values) != len(names):
            raise DataImportError(
                f"{where}: JointState field `{stream.joint_field}` has {len(values)} values for {len(names)} names"
            )
        index = {n: i for i, n in enumerate(names)}
        missing = [j for j in stream.joints if j not in index]
        if missing:
            raise DataImportError(f"{where}: joints {missing} not in the message's names {names}")
        return values[[index[j] for j in stream.joints]].astype(np.float32)
    values = np.asarray(msg.data, dtype=np.float32)
    if values.size == 0:
        raise DataImportError(f"{where}: `data` is empty")
    return values


@dataclass
class _BagScan:
    """Pass-1 result for one bag: timestamps per stream and where they came from."""

    path: Path
    stamps_ns: dict[str, np.ndarray]
    timestamp_source: dict[str, str]


def _raised_by_rosbags(exc: BaseException) -> bool:
    """Whether `exc` is rosbags' own error type or was raised inside rosbags' code (a struct / decode error)."""
    if type(exc).__module__.startswith("rosbags"):
        return True
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return tb is not None and f"{os.sep}rosbags{os.sep}" in tb.tb_frame.f_code.co_filename


@contextlib.contextmanager
def _reading_bag(path: Path):
    """`_open_reader(path)` as a context, with rosbags' own errors (bad file magic, a truncated chunk, ...)
    turned into a `DataImportError` naming the bag."""
    try:
        with _open_reader(path) as reader:
            yield reader
    except UsageError:
        raise
    except Exception as e:  # noqa: BLE001 - whatever rosbags raises for a file it cannot read
        if not _raised_by_rosbags(e):
            raise
        reason = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        raise DataImportError(f"bag {path}: not a readable ROS bag, or truncated ({reason})") from e


def _open_reader(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    # The default typestore is only used by ROS 2 bags without embedded definitions.
    return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def _connections(reader, streams: list[_Stream], bag: Path) -> dict[str, list]:
    """Connections per topic, after checking every topic exists with a supported message type."""
    topics = reader.topics
    out = {}
    for stream in streams:
        if stream.topic not in topics:
            raise DataImportError(
                f"bag {bag}: topic {stream.topic!r} ({stream.key}) not found; topics in the bag: {sorted(topics)}"
            )
        msgtype = topics[stream.topic].msgtype
        allowed = IMAGE_TYPES if stream.kind == "image" else VECTOR_TYPES
        if msgtype not in allowed:
            raise DataImportError(
                f"bag {bag}: topic {stream.topic!r} ({stream.key}) has type {msgtype}; expected one of {list(allowed)}"
            )
        if stream.msgtype and stream.msgtype != msgtype:
            raise DataImportError(
                f"bag {bag}: topic {stream.topic!r} has type {msgtype}, but {stream.msgtype} in the first bag"
            )
        if stream.kind == "vector" and msgtype != "sensor_msgs/msg/JointState" and stream.joints:
            raise DataImportError(
                f"bag {bag}: topic {stream.topic!r} is {msgtype}; joint names need a JointState"
            )
        stream.msgtype = msgtype
        out[stream.topic] = [c for c in reader.connections if c.topic == stream.topic]
    return out


def _scan_bag(path: Path, streams: list[_Stream], cfg: RosbagImportConfig, first: bool) -> _BagScan:
    """Pass 1: timestamps of every message of the selected topics; on the first bag, feature shapes."""
    header = defaultdict(list)
    receive = defaultdict(list)
    first_msg = {}
    with _reading_bag(path) as reader:
        conns = _connections(reader, streams, path)
        selected = [c for cs in conns.values() for c in cs]
        for conn, t_ns, raw in reader.messages(connections=selected):
            msg = reader.deserialize(raw, conn.msgtype)
            header[conn.topic].append(_header_stamp_ns(msg))
            receive[conn.topic].append(int(t_ns))
            if conn.topic not in first_msg:
                first_msg[conn.topic] = msg
    stamps, sources = {}, {}
    for stream in streams:
        if not receive[stream.topic]:
            raise DataImportError(f"bag {path}: topic {stream.topic!r} ({stream.key}) has no messages")
        hdr = np.asarray(header[stream.topic], dtype=np.int64)
        use_header = cfg.timestamps == "header" and bool(np.all(hdr > 0))
        if cfg.timestamps == "header" and not use_header:
            logging.warning(f"bag {path}: topic {stream.topic} has no header stamps; using the receive time")
        stamps[stream.key] = hdr if use_header else np.asarray(receive[stream.topic], dtype=np.int64)
        sources[stream.key] = "header" if use_header else "receive"
        if first:
            _init_stream(stream, first_msg[stream.topic], f"bag {path}, topic {stream.topic!r}")
    return _BagScan(path=path, stamps_ns=stamps, timestamp_source=sources)


def _init_stream(stream: _Stream, msg, where: str) -> None:
    """Fix a stream's joint names and shape from its first message."""
    is_joint_state = stream.kind == "vector" and stream.msgtype == "sensor_msgs/msg/JointState"
    if is_joint_state and stream.joints is None and list(msg.name):
        stream.joints = list(msg.name)
    value = _decode(stream, msg, where)
    stream.shape = tuple(value.shape)
    if stream.tactile and stream.calibration is not None:
        roi_w, roi_h = stream.calibration.roi_size
        if (value.shape[1], value.shape[0]) != (roi_w, roi_h):
            raise DataImportError(
                f"{where}: tactile frames are {value.shape[1]}x{value.shape[0]} but the calibration's rectified "
                f"`roi_size` is {roi_w}x{roi_h} (set --rectify=true for raw frames)"
            )


def _features(streams: list[_Stream], video: bool) -> dict[str, dict]:
    features = {}
    for s in streams:
        if s.kind == "image":
            features[s.key] = image_feature(s.shape, video=video and not s.tactile)
        else:
            names = s.joints or [f"{s.joint_field}_{i}" for i in range(s.shape[0])]
            features[s.key] = vector_feature(names)
    return features


def _write_bag(
    scan: _BagScan,
    sync: SyncResult,
    segments: list[tuple[int, int]],
    streams: list[_Stream],
    staged: StagedDataset,
    progress: bool,
) -> list[dict]:
    """Pass 2: decode the chosen messages and write the segments' frames; returns per-episode records."""
    from tqdm import tqdm

    frames = [k for start, stop in segments for k in range(start, stop)]
    segment_end = {stop - 1 for _, stop in segments}
    by_topic = defaultdict(list)
    for s in streams:
        by_topic[s.topic].append(s)
    # For each stream: which message each frame uses, and the last frame that uses each message.
    chosen = {s.key: sync.streams[s.key].indices for s in streams}
    last_use = {s.key: {} for s in streams}
    for k in frames:
        for s in streams:
            last_use[s.key][int(chosen[s.key][k])] = k
    cache: dict[str, dict[int, np.ndarray]] = {s.key: {} for s in streams}
    counters = defaultdict(int)
    records, episode_frames = [], []
    next_frame = 0

    def emit_ready() -> None:
        nonlocal next_frame, episode_frames
        while next_frame < len(frames):
            k = frames[next_frame]
            if any(int(chosen[s.key][k]) not in cache[s.key] for s in streams):
                return
            frame = {s.key: cache[s.key][int(chosen[s.key][k])] for s in streams}
            staged.add_frame(frame)
            episode_frames.append(k)
            for s in streams:
                idx = int(chosen[s.key][k])
                if last_use[s.key][idx] == k:
                    del cache[s.key][idx]
            if k in segment_end:
                staged.save_episode()
                records.append(
                    {
                        "episode_index": staged.num_episodes - 1,
                        "bag": str(scan.path),
                        "grid_frames": [episode_frames[0], episode_frames[-1] + 1],
                        "grid_start_ns": int(sync.grid_ns[episode_frames[0]]),
                        "source_stamps_ns": {
                            s.key: sync.streams[s.key].stamps_ns[episode_frames].tolist() for s in streams
                        },
                        "offsets_s": {
                            s.key: sync.streams[s.key].offsets_s[episode_frames].tolist() for s in streams
                        },
                    }
                )
                episode_frames = []
            next_frame += 1

    with _reading_bag(scan.path) as reader:
        conns = _connections(reader, streams, scan.path)
        selected = [c for cs in conns.values() for c in cs]
        total = sum(reader.topics[t].msgcount for t in conns)
        bar = tqdm(total=total, desc=scan.path.name, unit="msg", disable=not progress)
        for conn, _, raw in reader.messages(connections=selected):
            bar.update(1)
            ordinal = counters[conn.topic]
            counters[conn.topic] += 1
            wanted = [s for s in by_topic[conn.topic] if ordinal in last_use[s.key]]
            if not wanted:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            for s in wanted:
                where = f"bag {scan.path}, topic {conn.topic!r}, message {ordinal}"
                value = _decode(s, msg, where)
                if value.shape != s.shape:
                    raise DataImportError(
                        f"{where}: shape {value.shape} differs from the first message's {s.shape}"
                    )
                cache[s.key][ordinal] = value
            emit_ready()
        bar.close()
    emit_ready()
    if next_frame != len(frames):  # pragma: no cover - every chosen message is read above
        raise DataImportError(f"bag {scan.path}: {len(frames) - next_frame} frames could not be assembled")
    return records


def import_rosbags(cfg: RosbagImportConfig) -> ImportResult:
    """Import bags into a new `LeRobotDataset` at `cfg.dataset.root` (see the module docstring).

    Raises:
        DataImportError: Bad input (missing topic, unsupported type or encoding, no overlap, a gap with
            `on_gap="error"`, ...). Nothing is left in the output folder.
    """
    cfg.validate()
    bags = expand_bags(cfg.bags)
    calibrations = cfg.calibration.load()
    streams = _build_streams(cfg, calibrations)
    labels = {s.key: f"topic {s.topic!r}" for s in streams}
    scans, syncs = [], []
    for i, bag in enumerate(bags):
        scan = _scan_bag(bag, streams, cfg, first=i == 0)
        try:
            sync = sync_streams(scan.stamps_ns, cfg.fps, cfg.sync, cfg.tolerance_s, labels)
        except DataImportError as e:
            raise DataImportError(f"bag {bag}: {e}") from e
        if cfg.on_gap == "error" and not sync.accepted.all():
            k = int(np.flatnonzero(~sync.accepted)[0])
            worst = max(streams, key=lambda s: abs(sync.streams[s.key].offsets_s[k]))
            raise DataImportError(
                f"bag {bag}: at t={(sync.grid_ns[k] - sync.grid_ns[0]) / NS_PER_S:.3f} s topic {worst.topic!r} "
                f"has no message within {sync.tolerance_s:.4f} s (offset "
                f"{sync.streams[worst.key].offsets_s[k]:.4f} s); use --on_gap=split or a larger --tolerance_s"
            )
        scans.append(scan)
        syncs.append(sync)

    features = _features(streams, cfg.dataset.video)
    bag_reports, episodes = [], []
    with StagedDataset(cfg.dataset, cfg.fps, features) as staged:
        for scan, sync in zip(scans, syncs, strict=True):
            segments = sync.segments(cfg.min_episode_frames)
            all_runs = sync.segments(1)
            episodes += _write_bag(scan, sync, segments, streams, staged, cfg.progress)
            per_stream = sync.report()
            for s in streams:
                per_stream[s.key] |= {"topic": s.topic, "timestamp_source": scan.timestamp_source[s.key]}
            bag_reports.append(
                {
                    "bag": str(scan.path),
                    "grid_frames": len(sync.grid_ns),
                    "frames_accepted": int(sync.accepted.sum()),
                    "frames_written": sum(stop - start for start, stop in segments),
                    "segments": [list(seg) for seg in segments],
                    "segments_dropped_short": [list(r) for r in all_runs if r not in segments],
                    "streams": per_stream,
                }
            )
        report = {
            "importer": "lvtg-import-rosbag",
            "fps": cfg.fps,
            "sync": cfg.sync,
            "tolerance_s": syncs[0].tolerance_s,
            "timestamps": cfg.timestamps,
            "streams": {s.key: {"topic": s.topic, "msgtype": s.msgtype} for s in streams},
            "calibrated": {k: {"rectified": cfg.rectify} for k in calibrations},
            "bags": bag_reports,
            "episodes": episodes,
        }
        description = _card_description(cfg, streams, bags)
        root = staged.commit(calibrations, report, description)
        num_frames = staged.dataset.meta.total_frames
    if cfg.push_to_hub:
        push_dataset(root, cfg.dataset, description)
    return ImportResult(root=root, num_episodes=len(episodes), num_frames=num_frames, report=report)


def _card_description(cfg: RosbagImportConfig, streams: list[_Stream], bags: list[Path]) -> str:
    lines = [
        f"Imported from {len(bags)} ROS bag(s) with `lvtg-import-rosbag` (lerobot_lvtg): every stream resampled "
        f"at {cfg.fps} fps by `{cfg.sync}` timestamp ({cfg.timestamps} stamps), frames refused beyond "
        f"{(cfg.tolerance_s if cfg.tolerance_s is not None else 1 / cfg.fps):.4f} s. Tactile frames are stored "
        "losslessly (PNG); their calibrations, if any, are in `meta/lvtg_calibration/`, and the per-stream "
        "offsets in `meta/lvtg_import.json`.",
        "",
    ]
    lines += [f"- `{s.key}` <- `{s.topic}` ({s.msgtype})" for s in streams]
    return "\n".join(lines)


def format_report(result: ImportResult) -> str:
    """A human-readable summary: per bag and stream, the largest accepted offset and refused frames."""
    lines = [f"{result.num_episodes} episodes, {result.num_frames} frames -> {result.root}"]
    for bag in result.report["bags"]:
        lines.append(
            f"{bag['bag']}: {bag['frames_written']}/{bag['grid_frames']} grid frames written, "
            f"segments {bag['segments']}"
        )
        for key, s in bag["streams"].items():
            lines.append(
                f"  {key:<34} {s['topic']:<28} max offset {s['max_offset_s'] * 1e3:7.2f} ms  "
                f"mean {s['mean_offset_s'] * 1e3:6.2f} ms  refused {s['frames_refused']}  ({s['timestamp_source']} stamps)"
            )
    return "\n".join(lines)

"""Writing small ROS bags with real `sensor_msgs` messages (rosbags' own writer), for the importer tests."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from rosbags.typesys import Stores, get_typestore

NS = 1_000_000_000
# Stream times are offset by this epoch (a header stamp of 0 means "not set" in ROS).
EPOCH_S = 100.0


@dataclass
class Message:
    """One message to write: its header stamp, bag (receive) time, and payload."""

    stamp_ns: int
    receive_ns: int
    payload: dict = field(default_factory=dict)


def _store(ros2: bool):
    return get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)


def _header(ts, stamp_ns: int, seq: int, ros2: bool):
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // NS, nanosec=stamp_ns % NS)
    if ros2:
        return ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id="lvtg")
    return ts.types["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id="lvtg")


def image_msg(ts, header, rgb: np.ndarray, encoding: str, pad: int = 0):
    """A `sensor_msgs/Image` holding `rgb` (H, W, 3) converted to `encoding`, rows padded by `pad` bytes."""
    conv = {
        "rgb8": rgb,
        "bgr8": rgb[..., ::-1],
        "rgba8": np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2),
        "mono8": rgb[..., 0],
    }
    pixels = np.ascontiguousarray(conv.get(encoding, rgb))
    h, w = rgb.shape[:2]
    rows = pixels.reshape(h, -1)
    rows = np.concatenate([rows, np.zeros((h, pad), np.uint8)], axis=1)
    return ts.types["sensor_msgs/msg/Image"](
        header=header,
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=rows.shape[1],
        data=rows.reshape(-1).copy(),
    )


def compressed_msg(ts, header, rgb: np.ndarray, fmt: str):
    """A `sensor_msgs/CompressedImage` of `rgb` encoded by OpenCV (BGR order, as image_transport does)."""
    ext = ".png" if "png" in fmt else ".jpg"
    ok, buf = cv2.imencode(ext, rgb[..., ::-1])
    assert ok
    return ts.types["sensor_msgs/msg/CompressedImage"](header=header, format=fmt, data=buf.reshape(-1))


def joint_msg(ts, header, names: list[str], position: np.ndarray):
    """A `sensor_msgs/JointState` with positions only."""
    empty = np.zeros(0, np.float64)
    return ts.types["sensor_msgs/msg/JointState"](
        header=header,
        name=list(names),
        position=np.asarray(position, np.float64),
        velocity=empty,
        effort=empty,
    )


def write_bag(path: Path, topics: dict[str, tuple[str, list[Message]]], ros2: bool = False) -> Path:
    """Write `topics` = {topic: (kind, messages)}; kind is an encoding ("rgb8", ...), "jpeg"/"png" for
    CompressedImage, or "joints". Message payloads: {"rgb": array} or {"names": [...], "position": array}.
    Messages are written in receive-time order, as a recorder would."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2

    ts = _store(ros2)
    writer = Writer2(path, version=9) if ros2 else Writer1(path)
    serialize = ts.serialize_cdr if ros2 else ts.serialize_ros1
    with writer:
        conns = {}
        records = []
        for topic, (kind, messages) in topics.items():
            if kind == "joints":
                msgtype = "sensor_msgs/msg/JointState"
            elif kind in ("jpeg", "png") or ";" in kind:
                msgtype = "sensor_msgs/msg/CompressedImage"
            else:
                msgtype = "sensor_msgs/msg/Image"
            conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            for seq, m in enumerate(messages):
                header = _header(ts, m.stamp_ns, seq, ros2)
                if kind == "joints":
                    msg = joint_msg(ts, header, m.payload["names"], m.payload["position"])
                elif msgtype == "sensor_msgs/msg/CompressedImage":
                    msg = compressed_msg(ts, header, m.payload["rgb"], kind)
                else:
                    msg = image_msg(
                        ts, header, m.payload["rgb"], m.payload.get("encoding", kind), m.payload.get("pad", 0)
                    )
                records.append((m.receive_ns, topic, serialize(msg, msgtype)))
        for receive_ns, topic, data in sorted(records, key=lambda r: r[0]):
            writer.write(conns[topic], receive_ns, data)
    return path


def stream(
    rng: np.random.Generator,
    start_s: float,
    stop_s: float,
    rate_hz: float,
    jitter_s: float = 0.0,
    drop: tuple[float, float] | None = None,
    image_shape: tuple[int, int] | None = None,
    joints: list[str] | None = None,
) -> list[Message]:
    """A stream at `rate_hz` with uniform jitter, optional dropped interval [a, b) (seconds), random
    payloads (images of `image_shape` or joint positions), and 2..8 ms transport latency. Times are
    seconds after `EPOCH_S`."""
    out = []
    n = int(np.floor((stop_s - start_s) * rate_hz)) + 1
    for i in range(n):
        t = start_s + i / rate_hz + (rng.uniform(-jitter_s, jitter_s) if jitter_s else 0.0)
        if drop and drop[0] <= t < drop[1]:
            continue
        stamp = int(round((EPOCH_S + t) * NS))
        receive = stamp + int(rng.uniform(0.002, 0.008) * NS)
        if image_shape is not None:
            payload = {"rgb": rng.integers(0, 256, size=image_shape + (3,), dtype=np.uint8)}
        else:
            payload = {"names": list(joints), "position": rng.normal(size=len(joints))}
        out.append(Message(stamp, receive, payload))
    return out


def expected_choice(stamps_ns: list[int], grid_ns: int, mode: str) -> int:
    """Brute-force reference for the resampler: index of the message chosen for one grid time."""
    best = None
    for i, s in enumerate(stamps_ns):
        if mode == "nearest_older" and s > grid_ns:
            continue
        d = abs(grid_ns - s)
        # Ties go to the older message.
        if best is None or d < best[0] or (d == best[0] and s < stamps_ns[best[1]]):
            best = (d, i)
    return best[1]

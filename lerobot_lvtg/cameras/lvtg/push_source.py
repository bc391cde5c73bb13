"""In-process frame source of the `lvtg` camera: frames pushed by a simulator or a custom driver.

A producer in the same process opens a named channel and pushes raw frames; an `LVTGCamera` whose
`index_or_path` is ``push://<name>`` consumes them in its read thread, exactly like frames from a device:
LeRobot's colour conversion and size check, then the tactile calibration. Every pushed frame is captured
once, in order; the read thread blocks until the next push.

    channel = open_push_channel("sim/left", width=128, height=96)   # the producer, before connect()
    camera = LVTGCamera(LVTGCameraConfig(index_or_path="push://sim/left", width=128, height=96, fps=25,
                                         calibration_path="left.json"))
    camera.connect(warmup=False)             # the warm-up and drift check would wait for a stream
    channel.push(frame_bgr)                  # uint8 (96, 128, 3), BGR like an OpenCV device
    rectified = camera.async_read()          # that frame, rectified in the camera's read thread
    camera.disconnect(); channel.close()

The producer renders in its own thread (an OpenGL context is bound to the thread that made it); the camera
never calls back into the producer.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lerobot_lvtg.cameras.lvtg.configuration_lvtg import PUSH_NAME_PATTERN, PUSH_SCHEME, parse_push_path

__all__ = [
    "PUSH_SCHEME",
    "PushCapture",
    "PushChannel",
    "open_push_channel",
    "open_push_channels",
    "parse_push_path",
]

_CHANNELS: dict[str, PushChannel] = {}
_LOCK = threading.Lock()


class PushChannel:
    """A named queue of raw frames from a producer to one `LVTGCamera` (see the module docstring).

    Args:
        name: The channel name (the camera's `index_or_path` is ``push://<name>``).
        width: Frame width the producer promises (checked at `push`), or None.
        height: Frame height the producer promises, or None.
        maxsize: Frames queued before `push` blocks (the camera takes them one by one).
        timeout_s: How long `push` waits for room, and how long the camera's read thread waits for a frame
            before that read fails (LeRobot's read loop stops after 12 failed reads in a row).
    """

    def __init__(
        self,
        name: str,
        width: int | None = None,
        height: int | None = None,
        maxsize: int = 4,
        timeout_s: float = 10.0,
    ):
        if maxsize < 1:
            raise ValueError(f"`maxsize` must be >= 1, got {maxsize}")
        if timeout_s <= 0:
            raise ValueError(f"`timeout_s` must be > 0, got {timeout_s}")
        self.name = name
        self.width, self.height = width, height
        self.timeout_s = float(timeout_s)
        self._queue: queue.Queue[tuple[NDArray[Any], float]] = queue.Queue(maxsize=maxsize)
        self._closed = threading.Event()
        self.consumer: str | None = None  # the attached camera, by name

    @property
    def path(self) -> str:
        return f"{PUSH_SCHEME}{self.name}"

    def __repr__(self) -> str:
        return f"PushChannel({self.path})"

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def push(self, frame: NDArray[Any]) -> float:
        """Queue one raw frame (uint8 HxWx3, BGR as an OpenCV device delivers it; it is copied).

        Returns:
            The push time (`time.perf_counter()`), which the camera reports as the frame's capture time
            (`read_latest_with_timestamp`).

        Raises:
            ValueError: Not a uint8 HxWx3 frame, or not the size the channel was opened with.
            RuntimeError: The channel is closed.
            TimeoutError: The queue stayed full for `timeout_s` (no camera is consuming it).
        """
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"{self.path}: frames must be uint8 (H, W, 3), got {frame.dtype} {frame.shape}")
        h, w = frame.shape[:2]
        if (self.width is not None and w != self.width) or (self.height is not None and h != self.height):
            raise ValueError(
                f"{self.path}: frame is {w}x{h}, the channel was opened for {self.width}x{self.height}"
            )
        if self.closed:
            raise RuntimeError(f"{self.path} is closed")
        stamp = time.perf_counter()
        try:
            self._queue.put((frame.copy(), stamp), timeout=self.timeout_s)
        except queue.Full as e:
            raise TimeoutError(
                f"{self.path}: no camera took a frame for {self.timeout_s} s (consumer: {self.consumer}); "
                f"connect an lvtg camera with index_or_path={self.path}"
            ) from e
        return stamp

    def take(self, timeout_s: float) -> tuple[NDArray[Any], float] | None:
        """The next (frame, push time), waiting up to `timeout_s`; None if none came (or it is closed)."""
        try:
            return self._queue.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return None

    def close(self) -> None:
        """Close the channel and remove it from the registry (its camera's read thread then stops)."""
        self._closed.set()
        with _LOCK:
            if _CHANNELS.get(self.name) is self:
                del _CHANNELS[self.name]


def open_push_channel(name: str, **kwargs: Any) -> PushChannel:
    """Open (register) the channel ``push://<name>`` for this process; `kwargs` go to `PushChannel`.

    Raises:
        ValueError: The name is not a valid channel name.
        RuntimeError: A channel of that name is already open.
    """
    if not PUSH_NAME_PATTERN.fullmatch(name):
        raise ValueError(f"invalid push channel name {name!r} (letters, digits, '_', '-', '.', '/'-segments)")
    channel = PushChannel(name, **kwargs)
    with _LOCK:
        if name in _CHANNELS:
            raise RuntimeError(
                f"{PUSH_SCHEME}{name} is already open in this process (close it first); "
                f"open: {sorted(_CHANNELS)}"
            )
        _CHANNELS[name] = channel
    return channel


def open_push_channels(names: list[str], **kwargs: Any) -> list[PushChannel]:
    """Open several channels, all or none (the ones opened are closed again if one fails)."""
    opened: list[PushChannel] = []
    try:
        for name in names:
            opened.append(open_push_channel(name, **kwargs))
    except BaseException:
        for channel in opened:
            channel.close()
        raise
    return opened


class PushCapture:
    """A push channel behind the part of OpenCV's `VideoCapture` interface `LVTGCamera` uses.

    Attaches to the open channel at construction (`isOpened()` is False when there is none, or it already
    has a consumer: see `error`). Frame size properties are the channel's promised size (0 if unknown).
    """

    def __init__(self, path: Any, consumer: str):
        self.path = str(path)
        self.name = parse_push_path(path)
        self.error: str | None = None
        with _LOCK:
            channel = _CHANNELS.get(self.name) if self.name is not None else None
            if channel is None:
                self.error = (
                    f"no producer has opened {PUSH_SCHEME}{self.name} in this process (open channels: "
                    f"{sorted(_CHANNELS)}); the producer calls open_push_channel({self.name!r}) before "
                    "connect()"
                )
            elif channel.consumer is not None:
                self.error = f"{channel.path} is already consumed by {channel.consumer}"
                channel = None
            else:
                channel.consumer = consumer
        self.channel: PushChannel | None = channel

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self.channel is not None and not self.channel.closed

    def take(self, timeout_s: float) -> tuple[NDArray[Any], float] | None:
        """The next pushed (frame, push time) within `timeout_s`, or None."""
        if self.channel is None:
            return None
        return self.channel.take(timeout_s)

    @property
    def timeout_s(self) -> float:
        return self.channel.timeout_s if self.channel is not None else 0.0

    def get(self, prop_id: int) -> float:
        channel = self.channel
        values = {
            cv2.CAP_PROP_FRAME_WIDTH: (channel.width or 0) if channel else 0,
            cv2.CAP_PROP_FRAME_HEIGHT: (channel.height or 0) if channel else 0,
        }
        return float(values.get(prop_id, 0.0))

    def set(self, prop_id: int, value: float) -> bool:
        return False

    def release(self) -> None:
        """Detach from the channel (the producer keeps it open; another camera may attach)."""
        if self.channel is not None:
            with _LOCK:
                self.channel.consumer = None
            self.channel = None

    def getBackendName(self) -> str:  # noqa: N802 - OpenCV's name
        return "PUSH"

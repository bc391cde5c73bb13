"""Configuration of the LVTG tactile finger as a LeRobot camera (type `lvtg`)."""

import re
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

from lerobot.cameras.configs import CameraConfig, ColorMode
from lerobot.cameras.opencv.configuration_opencv import OpenCVCameraConfig

from lerobot_lvtg.constants import VIDEO_FILE_SUFFIXES

__all__ = [
    "LVTGCameraConfig",
    "PUSH_SCHEME",
    "TactileOutput",
    "parse_push_path",
]

# Frames pushed in-process (`push_source.py`): `index_or_path` "push://<name>". Names are "/"-separated
# segments of letters, digits, "_", "-", "."; no empty segment, because draccus parses `index_or_path` as a
# `Path`, which collapses "//" (push://a arrives as Path("push:/a"), still recognised).
PUSH_SCHEME = "push://"
PUSH_NAME_PATTERN = re.compile(r"[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*")
_PUSH_PATH = re.compile(r"push:/*(?P<name>.*)")


def parse_push_path(index_or_path: Any) -> str | None:
    """The channel name of a ``push://<name>`` source (str or the `Path` draccus makes of it), else None.

    Raises:
        ValueError: The value uses the push scheme but the name is empty or malformed.
    """
    if isinstance(index_or_path, int):
        return None
    match = _PUSH_PATH.fullmatch(str(index_or_path))
    if match is None:
        return None
    name = match.group("name")
    if not PUSH_NAME_PATTERN.fullmatch(name):
        raise ValueError(
            f"`index_or_path` {str(index_or_path)!r}: a push source is 'push://<name>', the name made of "
            "'/'-separated segments of letters, digits, '_', '-', '.' (e.g. 'push://sim/tactile_left')"
        )
    return name


class TactileOutput(StrEnum):
    """What the camera returns for each frame."""

    RAW = "raw"  # the frame as LeRobot's OpenCV camera returns it (colour-converted, rotated)
    RECTIFIED = "rectified"  # fisheye undistortion + ROI warp, one fused remap (the recording default)
    ENHANCED = "enhanced"  # rectified, then (dark, bright, corrected reference) contact channels

    @classmethod
    def _missing_(cls, value: object) -> None:
        raise ValueError(
            f"`output` is expected to be in {[m.value for m in cls]}, but {value!r} is provided."
        )


@CameraConfig.register_subclass("lvtg")
@dataclass
class LVTGCameraConfig(OpenCVCameraConfig):
    """An LVTG finger: LeRobot's OpenCV camera plus the tactile calibration, applied in the capture thread.

    `width`, `height` and `fps` are the *capture* settings (the paper's finger runs 640x480 at up to 90
    FPS). The frames the camera returns, and so the size a robot declares in `observation_features`, are
    the capture size for `output="raw"` and the calibration's `roi_size` otherwise.

    `index_or_path` may also be a video file or a folder of frames (PNG, JPEG, ...): these are played
    looping at `fps`, so tactile streams can be replayed and tests, demos and CI run without a device.
    For such sources `width`/`height` must match the recorded frames and `fps` sets the playback rate.

    Or ``push://<name>``: frames pushed in-process by a simulator or a custom driver
    (`lerobot_lvtg.cameras.lvtg.push_source.open_push_channel(name)`, opened before `connect()`). Each
    pushed frame (uint8 BGR, like a device's) is captured once, in order, and goes through the same
    colour conversion, size check and calibration as a device frame; the read thread blocks until the next
    push. `width`/`height` (the pushed size) are required; `fps` is the producer's nominal rate (no pacing).

    Example:
        ```python
        LVTGCameraConfig(index_or_path="/dev/video2", fps=90, width=640, height=480,
                         calibration_path="calib/left.json")  # rectified frames of the ROI size
        LVTGCameraConfig(index_or_path="recordings/left_raw/", fps=30, width=640, height=480,
                         calibration_path="calib/left.json", output="enhanced")
        LVTGCameraConfig(index_or_path="push://sim/tactile_left", fps=25, width=128, height=96,
                         calibration_path="sim/left.json", warmup_s=0)  # frames from a simulator
        ```
        On the command line: `--robot.cameras="{tactile_left: {type: lvtg, index_or_path: /dev/video2,
        width: 640, height: 480, fps: 90, calibration_path: calib/left.json}}"`.

    Args:
        calibration_path: The finger's calibration JSON (`lvtg-calibrate`). Required unless `output="raw"`;
            with `output="raw"` it is optional and only used for the drift check and dataset metadata.
        output: "raw", "rectified" (default) or "enhanced", see `TactileOutput`.
        loop: Rewind a video file / frame folder at its end (otherwise reads fail after the last frame).
        drift_threshold: Warn at connect when the mean absolute grey-level difference between fresh
            no-contact frames and the calibration's reference exceeds this (grey levels, 0-255). `None`
            disables the check. Gels wear and LEDs age; re-capture the reference when warned
            (`lvtg-capture-reference`). The default is a few times the sensor noise of a static gel.
        drift_num_frames: Frames averaged for the drift check.
    """

    calibration_path: Path | None = None
    output: str = TactileOutput.RECTIFIED.value
    # Hardware-free sources.
    loop: bool = True
    # Drift check at connect.
    drift_threshold: float | None = 8.0
    drift_num_frames: int = 5

    def __post_init__(self) -> None:
        super().__post_init__()
        self.output = TactileOutput(
            self.output
        ).value  # a plain string, so saved configs stay plain YAML/JSON
        if self.calibration_path is not None:
            self.calibration_path = Path(self.calibration_path)
        if self.output != TactileOutput.RAW.value and self.calibration_path is None:
            raise ValueError(
                f"`calibration_path` is required for output={self.output!r}; "
                "create one with `lvtg-calibrate`, or use output='raw'."
            )
        if self.calibration_path is not None and self.color_mode != ColorMode.RGB:
            raise ValueError(
                f"`color_mode` must be 'rgb' with a calibration (its reference and the enhancement's grey "
                f"levels are defined on RGB), but {self.color_mode.value!r} is provided."
            )
        if self.drift_threshold is not None and self.drift_threshold <= 0:
            raise ValueError(
                f"`drift_threshold` must be > 0 or None, but {self.drift_threshold} is provided."
            )
        if self.drift_num_frames < 1:
            raise ValueError(f"`drift_num_frames` must be >= 1, but {self.drift_num_frames} is provided.")
        for name in ("fps", "width", "height"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f"`{name}` must be > 0, but {value} is provided.")
        push_name = parse_push_path(self.index_or_path)
        if push_name is not None:
            # Kept as the canonical string: a `Path` would print "push:/<name>".
            self.index_or_path = f"{PUSH_SCHEME}{push_name}"
            if self.width is None or self.height is None:
                raise ValueError(
                    f"`width` and `height` are required for {self.index_or_path} (the size of pushed frames)."
                )
        elif isinstance(self.index_or_path, str):
            # draccus gives `int | Path` fields from YAML/CLI as the declared types, Python callers may
            # pass a str: normalise so that source detection below and in the camera sees one type.
            path = self.index_or_path
            self.index_or_path = int(path) if path.isdigit() else Path(path)
        if self.source_kind in ("video", "folder") and self.fps is None:
            raise ValueError(f"`fps` is required to play {self.index_or_path} (the playback rate).")

    @property
    def source_kind(self) -> str:
        """'device' (index or /dev path), 'video' (a recorded file), 'folder' (a folder of frames) or 'push'
        (frames pushed in-process, `push://<name>`)."""
        if isinstance(self.index_or_path, int):
            return "device"
        if parse_push_path(self.index_or_path) is not None:
            return "push"
        path = Path(self.index_or_path)
        if path.is_dir():
            return "folder"
        if path.suffix.lower() in VIDEO_FILE_SUFFIXES:
            return "video"
        return "device"

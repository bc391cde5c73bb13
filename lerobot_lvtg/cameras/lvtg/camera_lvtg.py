"""The LVTG finger as a LeRobot camera: LeRobot's OpenCV camera plus the tactile calibration.

Capture, threading, warm-up, `read()` / `async_read()` / `read_latest()` and error handling are
LeRobot's `OpenCVCamera` (lerobot/cameras/opencv/camera_opencv.py). This subclass only overrides:

* `_postprocess_image` (runs in the read thread): after LeRobot's colour conversion and rotation, the
  fused undistort + ROI remap (`TactileRectifier`) and, for `output="enhanced"`, the contact
  enhancement (`TactileEnhancer`). So every consumer gets calibrated frames at the capture rate.
* `_configure_capture_settings`: video files and frame folders cannot take `cap.set(...)`
  (LeRobot raises "failed to set capture_width"), so their size comes from the source (for pushed
  frames, from the config); the calibration is checked against the capture size here, so a mismatch is
  refused at connect.
* `_read_from_hardware`: file/folder sources are paced at `fps` and rewound at the end; pushed frames
  (`push://<name>`, `push_source.py`) are taken one by one as the producer pushes them; a failing
  device is retried at the frame period instead of in a tight loop; and the capture time of each raw
  frame is recorded for `read_latest_with_timestamp()`.
* `connect` / `is_connected`: open frame folders and push channels too (`FrameFolderCapture`,
  `PushCapture`), wait for a first frame and run the reference drift check.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from threading import Event
from typing import Any

import cv2
import numpy as np
from lerobot.cameras.opencv.camera_opencv import OpenCVCamera
from lerobot.utils.decorators import check_if_already_connected, check_if_not_connected
from lerobot.utils.errors import DeviceNotConnectedError
from numpy.typing import NDArray

from lerobot_lvtg.cameras.lvtg.configuration_lvtg import LVTGCameraConfig, TactileOutput
from lerobot_lvtg.cameras.lvtg.push_source import PushCapture
from lerobot_lvtg.constants import IMAGE_FILE_SUFFIXES
from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.tactile.enhance import TactileEnhancer
from lerobot_lvtg.tactile.rectify import TactileRectifier
from lerobot_lvtg.tactile.reference import average_frames

logger = logging.getLogger(__name__)

# Frame folders up to this many decoded bytes are kept in memory after the first pass (no re-decoding
# while replaying); larger ones are decoded frame by frame.
_FOLDER_CACHE_BYTES = 512 * 2**20


class FrameFolderCapture:
    """A folder of image files behind the part of OpenCV's `VideoCapture` interface the camera uses,
    played in file-name order.

    (Not a `cv2.VideoCapture` subclass: Python subclasses of it crash when garbage-collected with
    opencv-python 4.x. `LVTGCamera.is_connected` accepts it instead of LeRobot's isinstance check.)
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_FILE_SUFFIXES)
        self._position = 0
        self._cache: dict[int, NDArray[Any]] = {}
        self._width = self._height = 0
        first = cv2.imread(str(self.files[0]), cv2.IMREAD_COLOR) if self.files else None
        self._opened = first is not None
        if first is not None:
            self._height, self._width = first.shape[:2]
            self._cacheable = first.nbytes * len(self.files) <= _FOLDER_CACHE_BYTES

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self._opened

    def read(self, image: Any = None) -> tuple[bool, NDArray[Any] | None]:
        if not self._opened or self._position >= len(self.files):
            return False, None
        index = self._position
        self._position += 1
        frame = self._cache.get(index)
        if frame is None:
            frame = cv2.imread(str(self.files[index]), cv2.IMREAD_COLOR)
            if frame is None:
                return False, None
            if self._cacheable:
                self._cache[index] = frame
        return True, frame

    def get(self, prop_id: int) -> float:
        values = {
            cv2.CAP_PROP_FRAME_WIDTH: self._width,
            cv2.CAP_PROP_FRAME_HEIGHT: self._height,
            cv2.CAP_PROP_FRAME_COUNT: len(self.files),
            cv2.CAP_PROP_POS_FRAMES: self._position,
        }
        return float(values.get(prop_id, 0.0))

    def set(self, prop_id: int, value: float) -> bool:
        if prop_id == cv2.CAP_PROP_POS_FRAMES:
            self._position = int(value)
            return True
        return False

    def release(self) -> None:
        self._opened = False
        self._cache.clear()

    def getBackendName(self) -> str:  # noqa: N802 - OpenCV's name
        return "FOLDER"


class LVTGCamera(OpenCVCamera):
    """An LVTG tactile finger (see `LVTGCameraConfig`), returning raw, rectified or enhanced frames.

    Example:
        ```python
        camera = LVTGCamera(LVTGCameraConfig(index_or_path=0, fps=90, width=640, height=480,
                                             calibration_path="calib/left.json"))
        camera.connect()                      # refuses a calibration made for another frame size
        frame = camera.read_latest()          # uint8 (roi_h, roi_w, 3), rectified in the read thread
        frame, t = camera.read_latest_with_timestamp()  # t: time.perf_counter() at capture
        reference = camera.capture_reference(num_frames=30)  # no-contact reference from the live gel
        camera.save_calibration()             # writes it into the calibration file
        camera.disconnect()
        ```
    """

    def __init__(self, config: LVTGCameraConfig):
        # Loaded before OpenCVCamera.__init__, which calls our `_reset_connection_settings`.
        self._calibration_path = config.calibration_path
        self.calibration: TactileCalibration | None = (
            TactileCalibration.load(config.calibration_path) if config.calibration_path is not None else None
        )
        self.output = TactileOutput(config.output)
        self._rectifier, self._enhancer = self._make_transforms(self.calibration)
        super().__init__(config)
        self.config: LVTGCameraConfig = config
        self.source_kind = config.source_kind
        # Capture time of the raw frame being processed / of the published frame (see `latest_timestamp`).
        self._pending_capture_t: float | None = None
        self._latest_capture_t: float | None = None
        self._published_t: float | None = None
        self._next_due_t: float | None = None
        self._latest_rectified: NDArray[Any] | None = None
        self.drift: float | None = None

    def __str__(self) -> str:
        return f"{self.__class__.__name__}({self.index_or_path})"

    # Calibration --------------------------------------------------------------------------------

    def _make_transforms(
        self, calibration: TactileCalibration | None
    ) -> tuple[TactileRectifier | None, TactileEnhancer | None]:
        """The remap table and (for enhanced output) the enhancer of a calibration."""
        if calibration is None:  # only allowed with output="raw" (LVTGCameraConfig.__post_init__)
            return None, None
        enhancer = None
        if self.output == TactileOutput.ENHANCED:
            if calibration.reference is None:
                raise CalibrationError(
                    f"{self._calibration_path}: output='enhanced' needs a no-contact `reference` in the "
                    "calibration; capture one with `lvtg-capture-reference`, or use output='rectified'"
                )
            enhancer = TactileEnhancer(calibration.reference, calibration.alpha, calibration.gain)
        return TactileRectifier(calibration), enhancer

    @property
    def output_size(self) -> tuple[int, int] | None:
        """(width, height) of returned frames when fixed by the calibration, else None (raw output)."""
        if self.output == TactileOutput.RAW or self.calibration is None:
            return None
        return self.calibration.roi_size

    def _reset_connection_settings(self) -> None:
        # OpenCVCamera sets width/height (what robots put in `observation_features`) to the capture size;
        # with a calibrated output the camera returns the ROI size instead.
        super()._reset_connection_settings()
        if self.output_size is not None:
            self.width, self.height = self.output_size

    # Connection ---------------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        """Whether the source is open (LeRobot checks `isinstance(..., cv2.VideoCapture)`, which folder and
        push captures are not)."""
        return self.videocapture is not None and self.videocapture.isOpened()

    def _open_source(self) -> cv2.VideoCapture | FrameFolderCapture | PushCapture:
        if self.source_kind == "folder":
            return FrameFolderCapture(self.index_or_path)
        if self.source_kind == "push":
            return PushCapture(self.index_or_path, consumer=str(self))
        return cv2.VideoCapture(self.index_or_path, self.backend)

    @check_if_already_connected
    def connect(self, warmup: bool = True) -> None:
        """Open the device, video file, frame folder or push channel, check the calibration, start the read
        thread.

        Args:
            warmup: Read frames for `warmup_s`, wait for a first frame, and run the drift check.

        Raises:
            ConnectionError: The source cannot be opened or delivers no frame.
            RuntimeError: The device refuses the requested capture settings.
            CalibrationError: The calibration was made for another frame size.
        """
        cv2.setNumThreads(1)  # as OpenCVCamera.connect: one OpenCV thread per camera
        self.videocapture = self._open_source()
        if not self.videocapture.isOpened():
            hint = (
                self.videocapture.error
                if isinstance(self.videocapture, PushCapture)
                else "Run `lerobot-find-cameras opencv` to list devices, or check the video file / frame "
                "folder path."
            )
            self.videocapture.release()
            self.videocapture = None
            raise ConnectionError(f"Failed to open {self}: {hint}")
        try:
            self._configure_capture_settings()
            self._start_read_thread()
            if warmup:
                deadline = time.perf_counter() + self.warmup_s
                while time.perf_counter() < deadline:
                    self.async_read(timeout_ms=max(self.warmup_s, 1) * 1000)
                # At least one frame, whatever `warmup_s` is, so that `read_latest()` works at once.
                self._wait_first_frame(timeout_s=max(2.0, 20.0 / (self.fps or 30)))
                if self.config.drift_threshold is not None and self._has_reference():
                    self.check_drift()
        except BaseException:
            try:
                self._cleanup_resources()
            except Exception:
                logger.exception(f"Failed to fully clean up {self} after connect() failed.")
            self._reset_connection_settings()
            raise
        logger.info(f"{self} connected ({self.output.value} output, {self.width}x{self.height}).")

    def _wait_first_frame(self, timeout_s: float) -> None:
        deadline = time.perf_counter() + timeout_s
        while True:
            with self.frame_lock:
                if self.latest_frame is not None:
                    return
            if self.thread is None or not self.thread.is_alive() or time.perf_counter() > deadline:
                raise ConnectionError(f"{self} failed to capture a frame during warmup.")
            self.new_frame_event.wait(timeout=0.05)

    @check_if_not_connected
    def _configure_capture_settings(self) -> None:
        if self.source_kind == "device":
            # OpenCVCamera works with width/height = the (rotated) capture size; None takes the device's.
            self.width, self.height = self.config.width, self.config.height
            super()._configure_capture_settings()
        elif self.source_kind == "push":
            self._configure_push_source()
        else:
            self._configure_file_source()
        # Here width/height are the size of frames after LeRobot's rotation, i.e. what we calibrate.
        if self.calibration is not None:
            try:
                self.calibration.check_frame_size(self.width, self.height)
            except CalibrationError as e:
                raise CalibrationError(
                    f"{self}: {e}. The calibration {self.config.calibration_path} was made for another "
                    "capture size: set width/height to it or recalibrate with `lvtg-calibrate`."
                ) from e
        if self.output_size is not None:
            self.width, self.height = self.output_size

    def _configure_file_source(self) -> None:
        """Video files / frame folders: take the size from the source, play at the configured fps."""
        cap = self.videocapture
        if cap is None:
            raise DeviceNotConnectedError(f"{self} videocapture is not initialized")
        width = int(round(cap.get(cv2.CAP_PROP_FRAME_WIDTH)))
        height = int(round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if self.config.width is not None and self.config.height is not None:
            expected = (self.capture_width, self.capture_height)
            if (width, height) != expected:
                raise RuntimeError(
                    f"{self} frames are {width}x{height} but the config asks for "
                    f"width={self.config.width}, height={self.config.height} (a recorded source cannot be "
                    "resized; set width/height to its frame size)."
                )
        self.capture_width, self.capture_height = width, height
        rotated = self.rotation in (cv2.ROTATE_90_CLOCKWISE, cv2.ROTATE_90_COUNTERCLOCKWISE)
        self.width, self.height = (height, width) if rotated else (width, height)
        self.fps = self.config.fps
        self._next_due_t = None

    def _configure_push_source(self) -> None:
        """Pushed frames: the config's size (required for push sources), checked against the channel's."""
        self.width, self.height = self.config.width, self.config.height
        rotated = self.rotation in (cv2.ROTATE_90_CLOCKWISE, cv2.ROTATE_90_COUNTERCLOCKWISE)
        self.capture_width, self.capture_height = (
            (self.height, self.width) if rotated else (self.width, self.height)
        )
        cap = self.videocapture
        promised = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if all(promised) and promised != (self.capture_width, self.capture_height):
            raise RuntimeError(
                f"{self}: the producer pushes {promised[0]}x{promised[1]} frames but the config asks for "
                f"width={self.config.width}, height={self.config.height}."
            )
        self.fps = self.config.fps

    # Read thread ------------------------------------------------------------------------------

    def _wait(self, seconds: float) -> None:
        """Sleep that a disconnect interrupts (the read thread must stop within LeRobot's 2 s join)."""
        stop_event: Event | None = self.stop_event
        if seconds <= 0:
            return
        if stop_event is not None:
            stop_event.wait(seconds)
        else:
            time.sleep(seconds)

    def _frame_period(self) -> float:
        return 1.0 / float(self.fps) if self.fps else 1.0 / 30.0

    def _read_from_hardware(self) -> NDArray[Any]:
        if self.source_kind == "device":
            try:
                frame = super()._read_from_hardware()
            except RuntimeError:
                # LeRobot's read loop (`OpenCVCamera._read_loop`) retries a failed read at once and gives
                # up after 10 consecutive failures; an unplugged device fails instantly, so wait one frame
                # period per retry: the thread gives up after ~11 periods instead of spinning.
                self._wait(self._frame_period())
                raise
            self._pending_capture_t = time.perf_counter()
            return frame
        if self.source_kind == "push":
            return self._read_from_push_source()
        return self._read_from_file_source()

    def _read_from_push_source(self) -> NDArray[Any]:
        """The next pushed frame, waiting up to the channel's `timeout_s` (in slices, so that a disconnect
        stops the thread within LeRobot's 2 s join)."""
        cap = self.videocapture
        if not isinstance(cap, PushCapture):
            raise DeviceNotConnectedError(f"{self} push channel is not attached")
        deadline = time.perf_counter() + cap.timeout_s
        while True:
            stop_event = self.stop_event
            if stop_event is not None and stop_event.is_set():
                raise DeviceNotConnectedError(f"{self} is disconnecting")
            item = cap.take(timeout_s=min(0.05, deadline - time.perf_counter()))
            if item is not None:
                frame, self._pending_capture_t = item  # capture time = when the producer pushed it
                return frame
            if not cap.isOpened():
                # DeviceNotConnectedError ends LeRobot's read loop at once (`OpenCVCamera._read_loop`).
                logger.warning(f"{self}: the producer closed {self.index_or_path}; the read thread stops.")
                raise DeviceNotConnectedError(f"{self}: the producer closed {self.index_or_path}")
            if time.perf_counter() >= deadline:
                raise RuntimeError(
                    f"{self}: no frame was pushed to {self.index_or_path} within {cap.timeout_s} s"
                )

    def _read_from_file_source(self) -> NDArray[Any]:
        cap = self.videocapture
        if cap is None:
            raise DeviceNotConnectedError(f"{self} videocapture is not initialized")
        period = self._frame_period()
        now = time.perf_counter()
        if self._next_due_t is None or now - self._next_due_t > period:
            self._next_due_t = now  # first frame, or we fell behind by a frame: do not burst to catch up
        self._wait(self._next_due_t - now)
        self._next_due_t += period
        ok, frame = cap.read()
        if not ok and self.config.loop:
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = cap.read()
        if not ok or frame is None:
            self._wait(period)
            raise RuntimeError(f"{self} has no more frames (end of {self.index_or_path}, loop=False).")
        self._pending_capture_t = time.perf_counter()
        return frame

    def _postprocess_image(self, image: NDArray[Any]) -> NDArray[Any]:
        """LeRobot's colour conversion / rotation / size check, then the tactile calibration."""
        frame = super()._postprocess_image(image)
        if self.output == TactileOutput.RAW or self._rectifier is None:
            return frame
        rectified = self._rectifier(frame)
        if self.output == TactileOutput.RECTIFIED:
            return rectified
        self._latest_rectified = rectified
        return self._enhancer(rectified)

    # `OpenCVCamera._read_loop` publishes each frame as `latest_frame` / `latest_timestamp` under
    # `frame_lock` (`OpenCVCamera._read_loop`), with the time *after* processing. The property keeps that
    # value for LeRobot's `read_latest(max_age_ms)` and, in the same locked assignment, publishes the
    # capture time of the raw frame for `read_latest_with_timestamp()`.
    @property
    def latest_timestamp(self) -> float | None:
        return self._published_t

    @latest_timestamp.setter
    def latest_timestamp(self, value: float | None) -> None:
        self._published_t = value
        self._latest_capture_t = None if value is None else self._pending_capture_t

    @check_if_not_connected
    def read_latest_with_timestamp(self, max_age_ms: int = 500) -> tuple[NDArray[Any], float]:
        """`read_latest()` plus the frame's capture time (`time.perf_counter()` when the device returned it).

        Raises:
            TimeoutError: The latest frame is older than `max_age_ms`.
            RuntimeError: The read thread is not running or no frame was captured yet.
        """
        if self.thread is None or not self.thread.is_alive():
            raise RuntimeError(f"{self} read thread is not running.")
        with self.frame_lock:
            frame, capture_t = self.latest_frame, self._latest_capture_t
        if frame is None or capture_t is None:
            raise RuntimeError(f"{self} has not captured any frames yet.")
        age_ms = (time.perf_counter() - capture_t) * 1e3
        if age_ms > max_age_ms:
            raise TimeoutError(
                f"{self} latest frame is too old: {age_ms:.1f} ms (max allowed: {max_age_ms} ms)."
            )
        return frame, capture_t

    # Reference handling -----------------------------------------------------------------------

    def _has_reference(self) -> bool:
        return self.calibration is not None and self.calibration.reference is not None

    def _require_calibration(self) -> TactileCalibration:
        if self.calibration is None or self._rectifier is None:
            raise CalibrationError(f"{self} has no calibration: set `calibration_path` (lvtg-calibrate).")
        return self.calibration

    def read_rectified_frames(self, num_frames: int, timeout_ms: float = 1000) -> list[NDArray[Any]]:
        """`num_frames` distinct new frames as rectified patches, whatever the `output` mode."""
        self._require_calibration()
        frames = []
        for _ in range(num_frames):
            frame = self.async_read(timeout_ms=timeout_ms)  # waits for a frame not returned before
            if self.output == TactileOutput.RAW:
                frames.append(self._rectifier(frame))
            elif self.output == TactileOutput.RECTIFIED:
                frames.append(frame)
            else:
                # The rectified patch of the latest frame (or of the next one, if the thread has moved on:
                # either is a fresh frame, which is all an average of no-contact frames needs).
                frames.append(self._latest_rectified.copy())
        return frames

    @check_if_not_connected
    def measure_drift(self, num_frames: int | None = None) -> float:
        """Mean absolute difference (grey levels) between fresh frames and the stored reference.

        The fresh frames are averaged first, so sensor noise does not count as drift. The gel must be
        free of contact.
        """
        calibration = self._require_calibration()
        reference = calibration.require_reference()
        current = average_frames(self.read_rectified_frames(num_frames or self.config.drift_num_frames))
        return float(np.mean(np.abs(current.astype(np.float64) - reference.astype(np.float64))))

    @check_if_not_connected
    def check_drift(self) -> float:
        """Measure the drift (`measure_drift`), store it in `self.drift` and warn above the threshold."""
        self.drift = self.measure_drift()
        threshold = self.config.drift_threshold
        if threshold is not None and self.drift > threshold:
            logger.warning(
                f"{self}: the gel image differs from the calibration's no-contact reference by "
                f"{self.drift:.1f} grey levels on average (threshold {threshold}). Illumination or the gel "
                "has drifted: with nothing touching the gel, run `lvtg-capture-reference` to re-capture it."
            )
        return self.drift

    @check_if_not_connected
    def capture_reference(self, num_frames: int = 30) -> NDArray[Any]:
        """Capture the no-contact reference (mean of `num_frames` rectified frames) and use it from now on.

        The calibration in memory is updated (and, for enhanced output, the enhancer rebuilt); call
        `save_calibration()` to write it to the calibration file.

        Returns:
            The reference, uint8 (roi_h, roi_w, 3).
        """
        if num_frames < 1:
            raise ValueError(f"`num_frames` must be >= 1, got {num_frames}")
        calibration = self._require_calibration().replace(
            reference=average_frames(self.read_rectified_frames(num_frames))
        )
        rectifier, enhancer = self._make_transforms(calibration)
        with self.frame_lock:  # swap what the read thread uses in one step
            self.calibration, self._rectifier, self._enhancer = calibration, rectifier, enhancer
        return calibration.reference

    def save_calibration(self, path: str | Path | None = None) -> Path:
        """Write the (possibly re-referenced) calibration atomically, by default over `calibration_path`."""
        calibration = self._require_calibration()
        target = Path(path) if path is not None else self.config.calibration_path
        return calibration.save(target)

    # Discovery -------------------------------------------------------------------------------

    @staticmethod
    def find_cameras() -> list[dict[str, Any]]:
        """Candidate devices for LVTG fingers: every OpenCV video device (an LVTG finger is a UVC camera).

        Returns:
            LeRobot's `OpenCVCamera.find_cameras()` entries, with `type` "lvtg".
        """
        return [{**info, "type": "lvtg"} for info in OpenCVCamera.find_cameras()]

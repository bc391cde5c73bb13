"""The `lvtg` camera: registration, calibrated output from file/folder sources and from frames pushed
in-process, timestamps, faults, drift check and reference capture. Expected frames are computed directly
with TACTILE's rectifier and enhancer (or `enhance`, the plain definition) from the source frames."""

import contextlib
import logging
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from lerobot.cameras.configs import CameraConfig
from lerobot.cameras.utils import make_cameras_from_configs
from lerobot.utils.errors import DeviceNotConnectedError
from lvtg_test_sources import (
    RAW_SIZE,
    ROI_SIZE,
    make_calibration,
    raw_frames,
    write_ffv1_video,
    write_png_folder,
)

from lerobot_lvtg.cameras.lvtg import LVTGCamera, LVTGCameraConfig, open_push_channel
from lerobot_lvtg.scripts.lvtg_capture_reference import CaptureReferenceConfig, capture_reference
from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.tactile.enhance import enhance
from lerobot_lvtg.tactile.rectify import TactileRectifier

W, H = RAW_SIZE


@pytest.fixture
def source(tmp_path):
    """A 4-frame PNG folder and a calibration file whose reference is the rectified first frame."""
    frames = raw_frames(4)
    folder = write_png_folder(tmp_path / "frames", frames)
    cal_path = make_calibration(reference_from=frames[0]).save(tmp_path / "cal" / "left.json")
    return {"frames": frames, "folder": folder, "cal_path": cal_path, "tmp": tmp_path}


def _config(src, **kwargs) -> LVTGCameraConfig:
    defaults = {
        "index_or_path": src["folder"],
        "fps": 30,
        "width": W,
        "height": H,
        "calibration_path": src["cal_path"],
        "warmup_s": 0,
    }
    return LVTGCameraConfig(**{**defaults, **kwargs})


def _read_distinct(camera: LVTGCamera, n: int) -> list[np.ndarray]:
    return [camera.async_read(timeout_ms=2000) for _ in range(n)]


def _index_of(frame: np.ndarray, expected: list[np.ndarray]) -> int:
    matches = [i for i, e in enumerate(expected) if np.array_equal(frame, e)]
    assert len(matches) == 1, "frame is not bit-exactly one of the expected calibrated frames"
    return matches[0]


# Configuration ---------------------------------------------------------------------------------------


def test_registered_and_built_by_lerobot(source):
    assert CameraConfig.get_choice_class("lvtg") is LVTGCameraConfig
    camera = make_cameras_from_configs({"tactile_left": _config(source)})["tactile_left"]
    assert type(camera) is LVTGCamera
    # The declared frame size (what a robot puts in observation_features) is the ROI, before connect.
    assert (camera.width, camera.height) == ROI_SIZE


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"output": "warped"}, "`output` is expected to be in ['raw', 'rectified', 'enhanced']"),
        ({"calibration_path": None}, "`calibration_path` is required for output='rectified'"),
        ({"fps": None}, "`fps` is required to play"),
        ({"drift_threshold": 0.0}, "`drift_threshold` must be > 0"),
        ({"width": -5}, "`width` must be > 0"),
        ({"color_mode": "bgr"}, "`color_mode` must be 'rgb' with a calibration"),
    ],
    ids=["output", "calibration", "fps", "drift", "width", "color_mode"],
)
def test_config_errors_name_the_field(source, kwargs, message):
    with pytest.raises(ValueError) as e:
        _config(source, **kwargs)
    assert message in str(e.value)


def test_enhanced_output_needs_a_reference(source):
    path = make_calibration().save(source["tmp"] / "noref.json")
    with pytest.raises(CalibrationError, match="needs a no-contact `reference`"):
        LVTGCamera(_config(source, calibration_path=path, output="enhanced"))


# Calibrated output -----------------------------------------------------------------------------------


@pytest.mark.parametrize("output", ["raw", "rectified", "enhanced"])
def test_folder_source_returns_calibrated_frames_bit_exact(source, output):
    calibration = TactileCalibration.load(source["cal_path"])
    rectify = TactileRectifier(calibration)
    expected = {
        "raw": source["frames"],
        "rectified": [rectify(f) for f in source["frames"]],
        # `enhance` is the plain float64 definition, independent of the camera's precomputed enhancer.
        "enhanced": [
            enhance(rectify(f), calibration.reference, calibration.alpha, calibration.gain)
            for f in source["frames"]
        ],
    }[output]
    camera = LVTGCamera(_config(source, output=output))
    declared = (camera.height, camera.width)
    camera.connect()
    try:
        frames = _read_distinct(camera, 10)
        latest = camera.read_latest()
        synchronous = camera.read()
    finally:
        camera.disconnect()
    indices = [_index_of(f, expected) for f in [*frames, latest, synchronous]]
    assert all(f.shape == (*declared, 3) and f.dtype == np.uint8 for f in frames)
    # 10 reads of a 4-frame folder: playback looped back to an earlier frame at least once.
    assert any(b < a for a, b in zip(indices, indices[1:], strict=False))


def test_video_file_source_loops(source):
    video = write_ffv1_video(source["tmp"] / "left.avi", source["frames"])
    camera = LVTGCamera(_config(source, index_or_path=video))
    expected = [TactileRectifier(camera.calibration)(f) for f in source["frames"]]
    camera.connect()
    try:
        indices = [_index_of(f, expected) for f in _read_distinct(camera, 9)]
    finally:
        camera.disconnect()
    assert any(b < a for a, b in zip(indices, indices[1:], strict=False))


# LeRobot's read loop ends by raising in its thread (`OpenCVCamera._read_loop`): expected here.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_end_of_file_without_loop_stops_the_stream(source):
    camera = LVTGCamera(_config(source, loop=False, fps=60, drift_threshold=None))
    camera.connect()
    try:
        _wait_for(lambda: not camera.thread.is_alive(), timeout_s=10)
        with pytest.raises(RuntimeError, match="read thread is not running"):
            camera.read_latest()
    finally:
        camera.disconnect()


def test_timestamps(source):
    camera = LVTGCamera(_config(source))
    camera.connect()
    try:
        stamps = []
        for _ in range(3):
            camera.async_read(timeout_ms=2000)
            frame, t = camera.read_latest_with_timestamp()
            stamps.append(t)
            # Captured before it was published (LeRobot's `latest_timestamp`, used by read_latest's max age).
            assert t <= camera.latest_timestamp <= time.perf_counter()
        assert stamps == sorted(stamps) and len(set(stamps)) == 3
    finally:
        camera.disconnect()
    with pytest.raises(DeviceNotConnectedError):
        camera.read_latest_with_timestamp()


# Connect failures leave nothing open ------------------------------------------------------------------


def _assert_nothing_open(camera: LVTGCamera) -> None:
    assert not camera.is_connected
    assert camera.videocapture is None and camera.thread is None
    assert not any(t.name.startswith(str(camera)) for t in threading.enumerate())


def test_calibration_for_another_capture_size_is_refused_at_connect(source, tmp_path):
    small = [cv2.resize(f, (80, 60)) for f in source["frames"]]
    folder = write_png_folder(tmp_path / "small", small)
    camera = LVTGCamera(_config(source, index_or_path=folder, width=None, height=None))
    with pytest.raises(
        CalibrationError, match="frame size 80x60 does not match the calibration's `image_size` 96x72"
    ):
        camera.connect()
    _assert_nothing_open(camera)
    assert (camera.width, camera.height) == ROI_SIZE  # settings restored


def test_source_size_differing_from_config_is_refused(source):
    camera = LVTGCamera(_config(source, width=640, height=480, output="raw", calibration_path=None))
    with pytest.raises(RuntimeError, match="frames are 96x72 but the config asks for width=640, height=480"):
        camera.connect()
    _assert_nothing_open(camera)


def test_missing_source_fails_cleanly(source):
    camera = LVTGCamera(_config(source, index_or_path=source["tmp"] / "nothing.avi"))
    with pytest.raises(ConnectionError, match="Failed to open"):
        camera.connect()
    _assert_nothing_open(camera)


# A device double: OpenCV's VideoCapture interface, paced like a camera, that can be unplugged or hang.


class FakeDevice:
    """Delivers `frames` in a loop at `fps`; after `fail_after` reads it fails (unplugged) or blocks (hung)."""

    instances: list["FakeDevice"] = []
    frames: list[np.ndarray] = []
    fps = 60.0
    fail_after: int | None = None
    mode = "unplug"
    openable = {0}

    def __init__(self, index, backend=None):
        self.index = index
        self.opened = index in self.openable
        self.reads = self.failed_reads = 0
        self.released = threading.Event()
        FakeDevice.instances.append(self)

    def isOpened(self):  # noqa: N802
        return self.opened

    def get(self, prop):
        h, w = self.frames[0].shape[:2] if self.frames else (H, W)
        return {cv2.CAP_PROP_FRAME_WIDTH: w, cv2.CAP_PROP_FRAME_HEIGHT: h, cv2.CAP_PROP_FPS: self.fps}.get(
            prop, 0.0
        )

    def set(self, prop, value):
        return prop in (
            cv2.CAP_PROP_FRAME_WIDTH,
            cv2.CAP_PROP_FRAME_HEIGHT,
            cv2.CAP_PROP_FPS,
        ) and value == self.get(prop)

    def read(self):
        if self.fail_after is not None and self.reads >= self.fail_after:
            if self.mode == "hang":
                self.released.wait()  # a stuck driver: returns only once the capture is released
            self.failed_reads += 1
            return False, None
        time.sleep(1.0 / self.fps)
        frame = self.frames[self.reads % len(self.frames)]
        self.reads += 1
        return True, cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)

    def release(self):
        self.opened = False
        self.released.set()

    def getBackendName(self):  # noqa: N802
        return "FAKE"


@pytest.fixture
def fake_device(monkeypatch, source):
    FakeDevice.instances = []
    FakeDevice.frames = source["frames"]
    FakeDevice.fail_after = None
    FakeDevice.mode = "unplug"
    FakeDevice.openable = {0}
    monkeypatch.setattr(cv2, "VideoCapture", FakeDevice)  # also what LeRobot's OpenCVCamera opens
    return FakeDevice


def _wait_for(condition, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not reached in time"
        time.sleep(0.01)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_device_unplugged_mid_stream_fails_reads_without_busy_loop(fake_device, source):
    fake_device.fail_after = 8
    camera = LVTGCamera(_config(source, index_or_path=0, fps=60, drift_threshold=None))
    camera.connect()
    device = fake_device.instances[-1]
    _wait_for(lambda: not camera.thread.is_alive(), timeout_s=10)
    # LeRobot's read loop gives up at the 12th consecutive failure; each retry waited a frame period.
    assert device.failed_reads == 12
    time.sleep(0.1)
    assert device.failed_reads == 12  # nothing polls the dead device any more
    for read in (camera.read_latest, camera.async_read, camera.read):
        with pytest.raises(RuntimeError, match="read thread is not running"):
            read()
    camera.disconnect()
    assert device.released.is_set()


def test_hung_device_times_out_and_disconnects(fake_device, source):
    fake_device.fail_after = 5
    fake_device.mode = "hang"
    camera = LVTGCamera(_config(source, index_or_path=0, fps=60, drift_threshold=None))
    camera.connect()
    _wait_for(lambda: fake_device.instances[-1].reads >= 5, timeout_s=10)
    with contextlib.suppress(TimeoutError):
        camera.async_read(timeout_ms=100)  # the last frame before the hang, if not yet consumed
    with pytest.raises(TimeoutError):
        camera.async_read(timeout_ms=100)
    time.sleep(0.15)
    with pytest.raises(TimeoutError, match="latest frame is too old"):
        camera.read_latest(max_age_ms=100)
    camera.disconnect()  # releasing the capture unblocks the stuck read, the thread ends
    _assert_nothing_open(camera)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_device_without_frames_fails_connect_cleanly(fake_device, source):
    fake_device.fail_after = 0
    camera = LVTGCamera(_config(source, index_or_path=0, fps=60, drift_threshold=None))
    with pytest.raises(ConnectionError, match="failed to capture a frame"):
        camera.connect()
    assert fake_device.instances[-1].released.is_set()
    _assert_nothing_open(camera)


def test_find_cameras_lists_candidate_devices(fake_device, monkeypatch):
    fake_device.openable = {1, 4}
    # Off Linux, LeRobot's OpenCVCamera.find_cameras scans indices (on Linux, /dev/video*).
    monkeypatch.setattr("lerobot.cameras.opencv.camera_opencv.platform.system", lambda: "Darwin")
    found = LVTGCamera.find_cameras()
    assert [c["id"] for c in found] == [1, 4]
    assert all(c["type"] == "lvtg" and c["default_stream_profile"]["width"] == W for c in found)
    assert all(not d.opened for d in fake_device.instances)  # every probe was released


# Drift check and reference capture ---------------------------------------------------------------------


def test_drift_check_warns_beyond_threshold(source, tmp_path, caplog):
    static = write_png_folder(tmp_path / "static", source["frames"][:1])
    rectified = TactileRectifier(make_calibration())(source["frames"][0])
    # A reference 12 grey levels darker than today's gel (e.g. LEDs were dimmer at calibration time).
    drifted = make_calibration().replace(
        reference=(rectified.astype(np.int16) - 12).clip(0, 255).astype(np.uint8)
    )
    expected_drift = float(np.mean(np.abs(rectified.astype(float) - drifted.reference.astype(float))))
    for name, cal, warns in (
        ("same", make_calibration(source["frames"][0]), False),
        ("drift", drifted, True),
    ):
        path = cal.save(tmp_path / f"{name}.json")
        camera = LVTGCamera(_config(source, index_or_path=static, calibration_path=path, drift_threshold=8.0))
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            camera.connect()
        camera.disconnect()
        warned = any("drifted" in r.getMessage() for r in caplog.records)
        assert warned is warns
        assert camera.drift == pytest.approx(expected_drift if warns else 0.0, abs=1e-9)


def test_capture_reference_api_and_command(source, tmp_path):
    static = write_png_folder(tmp_path / "static", source["frames"][1:2])
    expected = TactileRectifier(make_calibration())(source["frames"][1])
    cal_path = make_calibration().save(tmp_path / "fresh.json")  # no reference yet

    camera = LVTGCamera(_config(source, index_or_path=static, calibration_path=cal_path))
    camera.connect()
    try:
        np.testing.assert_array_equal(camera.capture_reference(num_frames=3), expected)
        camera.save_calibration(tmp_path / "api.json")
    finally:
        camera.disconnect()
    np.testing.assert_array_equal(TactileCalibration.load(tmp_path / "api.json").reference, expected)

    cfg = CaptureReferenceConfig(
        camera=_config(source, index_or_path=static, calibration_path=cal_path), num_frames=3
    )
    written = capture_reference(cfg)
    assert written == cal_path
    reloaded = TactileCalibration.load(cal_path)
    np.testing.assert_array_equal(reloaded.reference, expected)
    # With the new reference the enhanced frame of the same gel has no contact: dark = bright = 0.
    camera = LVTGCamera(_config(source, index_or_path=static, calibration_path=cal_path, output="enhanced"))
    camera.connect()
    try:
        frame = camera.async_read(timeout_ms=2000)
    finally:
        camera.disconnect()
    assert not frame[..., :2].any()


# In-process push source ------------------------------------------------------------------------------


@contextlib.contextmanager
def _push_channel(name: str, **kwargs):
    channel = open_push_channel(name, **kwargs)
    try:
        yield channel
    finally:
        channel.close()


def _bgr(frame_rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame_rgb, cv2.COLOR_RGB2BGR)  # what a device (and so a producer) delivers


@pytest.mark.parametrize("output", ["raw", "rectified", "enhanced"])
def test_push_source_delivers_each_pushed_frame_calibrated_in_order(source, output):
    calibration = TactileCalibration.load(source["cal_path"])
    rectify = TactileRectifier(calibration)
    frames = raw_frames(6, seed=3, press=True)
    expected = {
        "raw": frames,
        "rectified": [rectify(f) for f in frames],
        "enhanced": [
            enhance(rectify(f), calibration.reference, calibration.alpha, calibration.gain) for f in frames
        ],
    }[output]
    name = f"test/{output}"
    config = _config(source, index_or_path=f"push://{name}", output=output, drift_threshold=None)
    assert config.source_kind == "push" and config.index_or_path == f"push://{name}"
    camera = make_cameras_from_configs({"tactile_left": config})["tactile_left"]
    assert type(camera) is LVTGCamera
    declared = (camera.height, camera.width)
    with _push_channel(name, width=W, height=H) as channel:
        stamps = [channel.push(_bgr(frames[0]))]  # pushed before connect: the warm-up's first frame
        camera.connect()
        try:
            received = [camera.async_read(timeout_ms=2000)]
            for frame in frames[1:]:
                stamps.append(channel.push(_bgr(frame)))
                received.append(camera.async_read(timeout_ms=2000))
                _, captured_t = camera.read_latest_with_timestamp()
                assert captured_t == stamps[-1]  # the capture time is the push time of that frame
            with pytest.raises(TimeoutError, match=f"push://{name}"):
                camera.async_read(timeout_ms=100)  # nothing new pushed: no frame is repeated
            latest = camera.read_latest()
        finally:
            camera.disconnect()
    assert not camera.is_connected and channel.consumer is None
    for got, want in zip([*received, latest], [*expected, expected[-1]], strict=True):
        assert got.shape == (*declared, 3) and got.dtype == np.uint8
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"index_or_path": "push://"}, "a push source is 'push://<name>'"),
        ({"index_or_path": "push://a b"}, "a push source is 'push://<name>'"),
        ({"index_or_path": "push://x", "width": None}, "`width` and `height` are required for push://x"),
    ],
    ids=["empty", "space", "size"],
)
def test_push_source_config_errors(source, kwargs, message):
    with pytest.raises(ValueError) as e:
        _config(source, **kwargs)
    assert message in str(e.value)


def test_push_path_as_draccus_parses_it():
    # draccus parses `index_or_path: push://sim/left` into a Path, which collapses "//".
    config = LVTGCameraConfig(index_or_path=Path("push://sim/left"), fps=25, width=W, height=H, output="raw")
    assert config.index_or_path == "push://sim/left" and config.source_kind == "push"


def test_push_source_connection_errors_name_the_channel(source):
    camera = LVTGCamera(_config(source, index_or_path="push://test/nobody", drift_threshold=None))
    with pytest.raises(
        ConnectionError, match=r"push://test/nobody\): no producer has opened push://test/nobody"
    ):
        camera.connect()
    _assert_nothing_open(camera)
    with _push_channel("test/sized", width=64, height=48) as channel:
        with pytest.raises(RuntimeError, match="already open"):
            open_push_channel("test/sized")
        with pytest.raises(
            ValueError, match=r"push://test/sized: frame is 96x72, the channel was opened for 64x48"
        ):
            channel.push(_bgr(raw_frames(1)[0]))
        sized = LVTGCamera(_config(source, index_or_path="push://test/sized", drift_threshold=None))
        with pytest.raises(RuntimeError, match="the producer pushes 64x48 frames but the config asks for"):
            sized.connect(warmup=False)
        _assert_nothing_open(sized)
    with _push_channel("test/shared"):
        first = LVTGCamera(_config(source, index_or_path="push://test/shared", drift_threshold=None))
        second = LVTGCamera(_config(source, index_or_path="push://test/shared", drift_threshold=None))
        first.connect(warmup=False)
        try:
            with pytest.raises(
                ConnectionError, match=r"already consumed by LVTGCamera\(push://test/shared\)"
            ):
                second.connect(warmup=False)
        finally:
            first.disconnect()


# LeRobot's read loop ends by raising in its thread (`OpenCVCamera._read_loop`): expected here.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_push_source_without_frames_times_out_into_lerobots_failure_path(source, caplog):
    camera = LVTGCamera(_config(source, index_or_path="push://test/silent", drift_threshold=None))
    with _push_channel("test/silent", timeout_s=0.05):
        with caplog.at_level(logging.WARNING):
            camera.connect(warmup=False)
            with pytest.raises(TimeoutError, match=r"camera LVTGCamera\(push://test/silent\) after 100 ms"):
                camera.async_read(timeout_ms=100)
            # Each read waits `timeout_s` and fails; LeRobot's loop stops at the 12th failure in a row.
            _wait_for(lambda: not camera.thread.is_alive(), timeout_s=10)
        assert "no frame was pushed to push://test/silent within 0.05 s" in caplog.text
        with pytest.raises(RuntimeError, match="read thread is not running"):
            camera.async_read()
        camera.disconnect()
    _assert_nothing_open(camera)


def test_push_source_closed_by_its_producer_stops_the_camera(source):
    camera = LVTGCamera(_config(source, index_or_path="push://test/closing", drift_threshold=None))
    channel = open_push_channel("test/closing")
    camera.connect(warmup=False)
    channel.push(_bgr(raw_frames(1)[0]))
    camera.async_read(timeout_ms=2000)
    channel.close()
    _wait_for(lambda: not camera.thread.is_alive(), timeout_s=2)  # at once, not after 12 timeouts
    assert not camera.is_connected
    with pytest.raises(RuntimeError, match="is closed"):
        channel.push(_bgr(raw_frames(1)[0]))
    camera.disconnect()
    _assert_nothing_open(camera)

"""Robot configs with LVTG fingers: `so101_follower_lvtg` and the ready recording configs in configs/robot,
loaded with LeRobot's own parser (draccus) and robot factory, without hardware."""

from pathlib import Path

import draccus
import numpy as np
import pytest
from lerobot.robots.utils import make_robot_from_config
from lerobot.scripts.lerobot_record import RecordConfig
from published_plugin_configs import register_published_plugin_configs

from lerobot_lvtg.cameras.lvtg import LVTGCamera, LVTGCameraConfig
from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT
from lerobot_lvtg.robots.so101_follower_lvtg import SO101FollowerLVTGConfig
from lerobot_lvtg.scripts.lvtg_record import LVTGRecordConfig
from lerobot_lvtg.tactile.calibration import TactileCalibration

CONFIGS = Path(__file__).parents[2] / "configs" / "robot"
ROI = (200, 120)  # (w, h) of the rectified patch in these tests


@pytest.fixture
def calibrations(tmp_path) -> dict[str, Path]:
    """Calibrations for the fingers' 640x480 capture, rectifying to 200x120."""
    paths = {}
    for i, name in enumerate((TACTILE_LEFT, TACTILE_RIGHT)):
        cal = TactileCalibration(
            camera_matrix=np.array([[300.0, 0.0, 319.5], [0.0, 300.0, 239.5], [0.0, 0.0, 1.0]]),
            dist_coeffs=np.array([0.05, -0.01, 0.0, 0.0]),
            image_size=(640, 480),
            roi_corners=np.array([[200.0 + i, 160.0], [440.0, 162.0], [442.0, 320.0], [198.0, 318.0]]),
            roi_size=ROI,
            alpha=0.8,
        )
        paths[name] = cal.save(tmp_path / f"{name}.json")
    return paths


def _overrides(calibrations, tmp_path) -> list[str]:
    return [
        f"--robot.{TACTILE_LEFT}.calibration_path={calibrations[TACTILE_LEFT]}",
        f"--robot.{TACTILE_RIGHT}.calibration_path={calibrations[TACTILE_RIGHT]}",
        f"--robot.calibration_dir={tmp_path / 'motor_calibration'}",
    ]


@pytest.mark.parametrize(
    "config_class", [RecordConfig, LVTGRecordConfig], ids=["lerobot-record", "lvtg-record"]
)
def test_so101_recording_config_loads_and_builds_the_robot(config_class, calibrations, tmp_path):
    cfg = draccus.parse(
        config_class,
        config_path=CONFIGS / "so101_follower_lvtg.yaml",
        args=_overrides(calibrations, tmp_path),
    )
    assert isinstance(cfg.robot, SO101FollowerLVTGConfig) and cfg.robot.type == "so101_follower_lvtg"
    assert (
        type(cfg.teleop).__name__ == "SOLeaderTeleopConfig"
    )  # `.type` says so100_leader: one class, two names
    assert set(cfg.robot.cameras) == {"front", TACTILE_LEFT, TACTILE_RIGHT}
    for name in (TACTILE_LEFT, TACTILE_RIGHT):
        finger = cfg.robot.cameras[name]
        assert isinstance(finger, LVTGCameraConfig)
        assert (finger.width, finger.height, finger.output) == (640, 480, "rectified")
        assert finger.calibration_path == calibrations[name]  # CLI override reached the merged camera

    robot = make_robot_from_config(cfg.robot)  # LeRobot's factory; nothing is opened
    assert type(robot).__name__ == "SO101FollowerLVTG" and robot.name == "so_follower"
    assert isinstance(robot.cameras[TACTILE_LEFT], LVTGCamera)
    features = robot.observation_features
    joints = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
    assert [k for k, v in features.items() if v is float] == [f"{j}.pos" for j in joints]
    assert features["front"] == (480, 640, 3)
    # The fingers declare the size of the frames they return: the calibration's ROI, not the capture size.
    assert features[TACTILE_LEFT] == features[TACTILE_RIGHT] == (ROI[1], ROI[0], 3)


def test_finger_set_twice_is_an_error(calibrations):
    finger = LVTGCameraConfig(
        index_or_path=2, width=640, height=480, fps=30, calibration_path=calibrations[TACTILE_LEFT]
    )
    other = LVTGCameraConfig(
        index_or_path=4, width=640, height=480, fps=30, calibration_path=calibrations[TACTILE_LEFT]
    )
    with pytest.raises(ValueError, match="already has a camera named 'tactile_left'"):
        SO101FollowerLVTGConfig(port="/dev/null", cameras={TACTILE_LEFT: other}, tactile_left=finger)
    # A config LeRobot wrote back (camera already merged, same settings) loads again.
    merged = SO101FollowerLVTGConfig(port="/dev/null", tactile_left=finger)
    again = SO101FollowerLVTGConfig(port="/dev/null", cameras=dict(merged.cameras), tactile_left=finger)
    assert again.cameras == {TACTILE_LEFT: finger}


def test_finger_without_capture_size_is_refused_by_lerobot(calibrations):
    finger = LVTGCameraConfig(index_or_path=2, fps=30, calibration_path=calibrations[TACTILE_LEFT])
    with pytest.raises(ValueError, match="Specifying 'width' is required"):
        SO101FollowerLVTGConfig(port="/dev/null", tactile_left=finger)


class _FakeBus:
    """Stands in for the Feetech bus (no serial port here)."""

    is_connected = False
    is_calibrated = True

    def connect(self):
        self.is_connected = True

    def disconnect(self, disable_torque=True):
        self.is_connected = False


def test_failed_finger_connect_leaves_the_robot_closed(calibrations, tmp_path):
    finger = LVTGCameraConfig(
        index_or_path=tmp_path / "missing.avi", width=640, height=480, fps=30,
        calibration_path=calibrations[TACTILE_LEFT], warmup_s=0,
    )  # fmt: skip
    robot = make_robot_from_config(
        SO101FollowerLVTGConfig(port="/dev/null", tactile_left=finger, calibration_dir=tmp_path / "motors")
    )
    robot.bus = _FakeBus()
    with pytest.raises(ConnectionError, match="Failed to open"):
        robot.connect()
    assert not robot.bus.is_connected
    assert not any(cam.is_connected for cam in robot.cameras.values())


@pytest.mark.parametrize(
    "file_name, robot_type, teleop_type",
    [("piper_lvtg.yaml", "piper_follower", "piper_leader"), ("lebai_lm3_lvtg.yaml", "lerobot_lebai", "lerobot_teleoperator_teleop")],
    ids=["piper", "lebai"],
)  # fmt: skip
def test_plugin_robot_configs_load(file_name, robot_type, teleop_type):
    register_published_plugin_configs()
    # (draccus cannot override single entries of the `cameras` dict from the CLI; the paths stay the file's.)
    cfg = draccus.parse(RecordConfig, config_path=CONFIGS / file_name, args=[])
    assert (cfg.robot.type, cfg.teleop.type) == (robot_type, teleop_type)
    assert set(cfg.robot.cameras) == {"front", TACTILE_LEFT, TACTILE_RIGHT}
    for name in (TACTILE_LEFT, TACTILE_RIGHT):
        finger = cfg.robot.cameras[name]
        assert isinstance(finger, LVTGCameraConfig)
        assert (finger.width, finger.height, finger.fps) == (640, 480, 30)
        assert finger.calibration_path == Path(f"calib/{name}.json")

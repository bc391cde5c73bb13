"""SO-101 follower arm with two LVTG fingers (robot type `so101_follower_lvtg`)."""

from dataclasses import dataclass

from lerobot.robots.config import RobotConfig
from lerobot.robots.so_follower.config_so_follower import SOFollowerRobotConfig

from lerobot_lvtg.cameras.lvtg.configuration_lvtg import LVTGCameraConfig
from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT

__all__ = ["SO101FollowerLVTGConfig"]


@RobotConfig.register_subclass("so101_follower_lvtg")
@dataclass
class SO101FollowerLVTGConfig(SOFollowerRobotConfig):
    """LeRobot's SO-101 follower (`SOFollowerRobotConfig`, see its fields) plus the two LVTG fingers.

    The fingers become the cameras `tactile_left` and `tactile_right` next to the RGB cameras in
    `cameras`, so `observation_features` and the recorded dataset have `observation.images.tactile_left`
    / `tactile_right` with the calibrated frame size.

    Example:
        ```bash
        lvtg-record --robot.type=so101_follower_lvtg --robot.port=/dev/ttyACM0 --robot.id=arm \\
          --robot.cameras="{front: {type: opencv, index_or_path: 0, width: 640, height: 480, fps: 30}}" \\
          --robot.tactile_left="{index_or_path: /dev/video2, width: 640, height: 480, fps: 30,
                                 calibration_path: calib/left.json}" \\
          --robot.tactile_right="{index_or_path: /dev/video4, width: 640, height: 480, fps: 30,
                                  calibration_path: calib/right.json}" ...
        ```

    Args:
        tactile_left: The left finger (camera name `tactile_left`), or None for none.
        tactile_right: The right finger (camera name `tactile_right`), or None for none.
    """

    tactile_left: LVTGCameraConfig | None = None
    tactile_right: LVTGCameraConfig | None = None

    def __post_init__(self) -> None:
        for name, finger in ((TACTILE_LEFT, self.tactile_left), (TACTILE_RIGHT, self.tactile_right)):
            if finger is None:
                continue
            if not isinstance(finger, LVTGCameraConfig):
                raise ValueError(f"`{name}` must be an `lvtg` camera config, got {type(finger).__name__}")
            existing = self.cameras.get(name)
            # A config written back by LeRobot (train/dataset configs) already holds the merged camera.
            if existing is not None and existing != finger:
                raise ValueError(
                    f"`cameras` already has a camera named {name!r}; set the finger either in `{name}` or in "
                    "`cameras`, not both."
                )
            self.cameras[name] = finger
        super().__post_init__()  # RobotConfig: every camera needs width, height and fps

"""SO-101 follower with LVTG fingers: LeRobot's `SOFollower`, with its cameras from the merged config."""

import logging

from lerobot.robots.so_follower.so_follower import SOFollower

from lerobot_lvtg.robots.so101_follower_lvtg.config_so101_follower_lvtg import SO101FollowerLVTGConfig

logger = logging.getLogger(__name__)


class SO101FollowerLVTG(SOFollower):
    """`SOFollower` whose `cameras` include the LVTG fingers (merged by `SO101FollowerLVTGConfig`).

    `name` stays LeRobot's "so_follower" so the arm's motor calibration files (and `robot_type` in
    datasets) are shared with the plain SO-101 follower.
    """

    config_class = SO101FollowerLVTGConfig
    name = "so_follower"

    def connect(self, calibrate: bool = True) -> None:
        """`SOFollower.connect`, but a camera that fails to connect leaves no device half-open."""
        try:
            super().connect(calibrate)
        except BaseException:
            for cam in self.cameras.values():
                if cam.is_connected:
                    cam.disconnect()
            if self.bus.is_connected:
                self.bus.disconnect(self.config.disable_torque_on_disconnect)
            raise

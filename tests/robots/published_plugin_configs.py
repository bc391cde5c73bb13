"""Config classes of the published LeRobot plugins that `configs/robot/` targets, for parsing tests.

The plugins themselves are not dependencies of lerobot_lvtg (their drivers pull in CAN / vendor SDKs),
so the tests register these mirrors of their *config* dataclasses (fields and registered type names as
published on PyPI, versions below) unless the real plugin is installed, in which case its own classes
are used. Only the configs: no driver is imitated.

* `lerobot_robot_wego_piper` 0.3.1 (import `lerobot_robot_piper`): `piper_follower`, `piper_leader`.
* `lerobot_lebai` 0.0.3: `lerobot_lebai`.
* `lerobot_teleoperator_teleop` 0.0.2: `lerobot_teleoperator_teleop`.
"""

import contextlib
import importlib
from dataclasses import dataclass, field

from lerobot.cameras import CameraConfig
from lerobot.robots.config import RobotConfig
from lerobot.teleoperators.config import TeleoperatorConfig


def register_published_plugin_configs() -> None:
    """Import the real plugins where installed; register mirrors for the types still missing (idempotent)."""
    for module in ("lerobot_robot_piper", "lerobot_lebai", "lerobot_teleoperator_teleop"):
        with contextlib.suppress(ImportError):
            importlib.import_module(module)
    robots, teleops = RobotConfig.get_known_choices(), TeleoperatorConfig.get_known_choices()
    if "piper_follower" not in robots:

        @RobotConfig.register_subclass("piper_follower")
        @dataclass(kw_only=True)
        class PiperFollowerConfig(RobotConfig):
            port: str
            disable_torque_on_disconnect: bool = True
            cameras: dict[str, CameraConfig] = field(default_factory=dict)
            max_relative_target: float | dict[str, float] | None = None

    if "piper_leader" not in teleops:

        @TeleoperatorConfig.register_subclass("piper_leader")
        @dataclass
        class PiperLeaderConfig(TeleoperatorConfig):
            port: str
            gripper_open_pos: float = 50.0

    if "lerobot_lebai" not in robots:

        @RobotConfig.register_subclass("lerobot_lebai")
        @dataclass
        class LebaiConfig(RobotConfig):
            ip: str = "192.168.1.184"
            port: int = 3031
            gripper_force: int = 100
            a: int = 1
            v: int = 1
            r: int = 0
            use_effort: bool = False
            use_velocity: bool = True
            use_acceleration: bool = True
            cameras: dict[str, CameraConfig] = field(default_factory=dict)

    if "lerobot_teleoperator_teleop" not in teleops:

        @TeleoperatorConfig.register_subclass("lerobot_teleoperator_teleop")
        @dataclass
        class TeleopConfig(TeleoperatorConfig):
            port: str = "4443"
            host: str = "0.0.0.0"
            use_gripper: bool = True

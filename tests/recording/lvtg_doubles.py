"""Hardware-free robot and teleoperator doubles for driving LeRobot's real `record()` (tests only).

LeRobot's own mock robot is not in the wheel and rejects cameras (LEROBOT_NOTES §3), so this double
is a 7-joint arm with a synthetic RGB `front` image plus whatever cameras its config lists (here two
`lvtg` fingers reading files). It keeps every camera frame it handed to `record()`, so a test can
compare the dataset with what the robot observed. LeRobot finds the classes from the config class names
(`make_device_from_device_class`: `LVTGTestArmConfig` -> `LVTGTestArm` in this module).
"""

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from lerobot.cameras import CameraConfig, make_cameras_from_configs
from lerobot.robots.config import RobotConfig
from lerobot.robots.robot import Robot
from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.teleoperators.teleoperator import Teleoperator

JOINTS = [f"joint_{i}.pos" for i in range(1, 7)] + ["gripper.pos"]
FRONT_SIZE = (64, 64)  # (h, w); SVT-AV1 wants at least 64x64


@RobotConfig.register_subclass("lvtg_test_arm")
@dataclass
class LVTGTestArmConfig(RobotConfig):
    cameras: dict[str, CameraConfig] = field(default_factory=dict)


class LVTGTestArm(Robot):
    config_class = LVTGTestArmConfig
    name = "lvtg_test_arm"
    instances: list["LVTGTestArm"] = []

    def __init__(self, config: LVTGTestArmConfig):
        super().__init__(config)
        self.config = config
        self.cameras = make_cameras_from_configs(config.cameras)
        self.observed: dict[str, list[np.ndarray]] = {name: [] for name in self.cameras}
        self.state = np.zeros(len(JOINTS))
        self._connected = False
        LVTGTestArm.instances.append(self)

    @cached_property
    def observation_features(self) -> dict:
        cams = {name: (cam.height, cam.width, 3) for name, cam in self.cameras.items()}
        return {**dict.fromkeys(JOINTS, float), "front": (*FRONT_SIZE, 3), **cams}

    @cached_property
    def action_features(self) -> dict:
        return dict.fromkeys(JOINTS, float)

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, calibrate: bool = True) -> None:
        for cam in self.cameras.values():
            cam.connect()
        self._connected = True

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_observation(self) -> dict:
        obs = {joint: float(v) for joint, v in zip(JOINTS, self.state, strict=True)}
        front = np.zeros((*FRONT_SIZE, 3), np.uint8)
        front[:, : 8 + int(40 * (1 + np.sin(self.state[0]))) // 2] = (200, 60, 30)
        obs["front"] = front
        for name, cam in self.cameras.items():
            # Generous max age: on a loaded 2-core CI the encoder threads can starve the capture threads.
            obs[name] = cam.read_latest(max_age_ms=5000)
            self.observed[name].append(obs[name])
        return obs

    def send_action(self, action: dict) -> dict:
        self.state = np.array([action[j] for j in JOINTS])
        return action

    def disconnect(self) -> None:
        for cam in self.cameras.values():
            cam.disconnect()
        self._connected = False


@TeleoperatorConfig.register_subclass("lvtg_test_teleop")
@dataclass
class LVTGTestTeleopConfig(TeleoperatorConfig):
    pass


class LVTGTestTeleop(Teleoperator):
    """Replays a smooth joint trajectory."""

    config_class = LVTGTestTeleopConfig
    name = "lvtg_test_teleop"

    def __init__(self, config: LVTGTestTeleopConfig):
        super().__init__(config)
        self._connected = False
        self._step = 0

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(JOINTS, float)

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_action(self) -> dict:
        self._step += 1
        return {joint: float(np.sin(0.1 * self._step + i)) for i, joint in enumerate(JOINTS)}

    def send_feedback(self, feedback: dict) -> None:
        pass

    def disconnect(self) -> None:
        self._connected = False

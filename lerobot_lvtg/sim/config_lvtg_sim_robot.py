"""Config of the simulated LVTG robot (``--robot.type=lvtg_sim``); the robot class is `lvtg_sim_robot.py`."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.robots.config import RobotConfig

from lerobot_lvtg.sim.configuration_lvtg_sim import SIM_TASK_EPISODE_LENGTH, TACTILE_OUTPUTS


@RobotConfig.register_subclass("lvtg_sim")
@dataclass
class LVTGSimRobotConfig(RobotConfig):
    """A simulated LVTG gripper on an x/y/z stage, for stock `lerobot-record` / `lerobot-rollout`.

    The robot owns one `LVTGSimEnv` in a process-level registry keyed by its `id`; the `lvtg_sim_expert`
    teleoperator with the same `id` drives it. Each `send_action` advances the sim one 25 Hz step; once
    an episode ends (success, failure or the horizon) the next action starts a new one with the next seed.

    The cameras are rendered by the sim itself: ``front`` (RGB) and ``tactile_left`` / ``tactile_right``
    (the sim fingers' raw frames rectified with their shipped calibration, the `lvtg` camera's default
    output) — the `lvtg` camera type reads devices, video files and frame folders, not an in-process sim.

    Args:
        task: "fragile_grasp", "wipe" or "pour".
        seed: Seed of the first episode (episode i uses seed + i).
        image_size: Height = width of the front camera.
        tactile: "rectified" or "raw" tactile frames.
        wrist: Also render a wrist camera.
    """

    task: str = "fragile_grasp"
    seed: int = 0
    image_size: int = 96
    tactile: str = "rectified"
    wrist: bool = False

    def __post_init__(self):
        super().__post_init__()
        if self.task not in SIM_TASK_EPISODE_LENGTH:
            raise ValueError(f"`task` must be one of {sorted(SIM_TASK_EPISODE_LENGTH)}, got {self.task!r}")
        if self.tactile not in TACTILE_OUTPUTS:
            raise ValueError(f"`tactile` must be one of {list(TACTILE_OUTPUTS)}, got {self.tactile!r}")

"""Constants of the simulated benchmark, and the checks of its options: the leaf every sim module imports.

Nothing here imports MuJoCo or any other sim module, so the LeRobot configs at the top (`EnvConfig`,
robot, teleoperator) and the physics at the bottom read the same values without an import cycle.
"""

from __future__ import annotations

from pathlib import Path

# The task list, with each task's truncation horizon in control steps (the task classes read theirs here).
SIM_TASK_EPISODE_LENGTH = {"fragile_grasp": 175, "wipe": 150, "pour": 175}
SIM_TASKS = tuple(SIM_TASK_EPISODE_LENGTH)
SIM_FPS = 25
TACTILE_RAW_SIZE = (128, 96)  # (w, h) of a simulated finger's raw camera frame
TACTILE_ROI_SIZE = (64, 48)  # (w, h) of the rectified gel patch
# The sim fingers' shipped calibration files (`<finger>.json`, written by `python -m lerobot_lvtg.sim.fingers`).
SIM_CALIBRATION_DIR = Path(__file__).parent / "assets" / "calibration"
STATE_NAMES = ["hand_x", "hand_y", "hand_z", "gripper"]
OBS_TYPES = ("pixels_agent_pos", "agent_pos")
TACTILE_OUTPUTS = ("rectified", "raw")
MIN_IMAGE_SIZE = 16
GYM_NAMESPACE = "gym_lvtg_sim"


def check_task(task: str | None) -> str:
    """`task` if it is a sim task, else a ValueError listing them."""
    if task not in SIM_TASK_EPISODE_LENGTH:
        raise ValueError(
            f"`task` must be one of {sorted(SIM_TASK_EPISODE_LENGTH)} (the available tasks), got {task!r}"
        )
    return task


def check_env_options(
    obs_type: str, tactile: str, image_size: int, episode_length: int | None = None
) -> None:
    """The env options shared by the gym env and its LeRobot `EnvConfig`; errors name the field."""
    if obs_type not in OBS_TYPES:
        raise ValueError(f"`obs_type` must be one of {list(OBS_TYPES)}, got {obs_type!r}")
    if tactile not in TACTILE_OUTPUTS:
        raise ValueError(f"`tactile` must be one of {list(TACTILE_OUTPUTS)}, got {tactile!r}")
    if image_size < MIN_IMAGE_SIZE:
        raise ValueError(f"`image_size` must be >= {MIN_IMAGE_SIZE}, got {image_size}")
    if episode_length is not None and episode_length < 1:
        raise ValueError(f"`episode_length` must be positive, got {episode_length}")


def register_gym_envs() -> None:
    """Register ``gym_lvtg_sim/<task>`` for every task (idempotent; MuJoCo loads only on `gym.make`)."""
    import gymnasium as gym
    from gymnasium.envs.registration import registry

    for name, steps in SIM_TASK_EPISODE_LENGTH.items():
        env_id = f"{GYM_NAMESPACE}/{name}"
        if env_id not in registry:
            gym.register(
                id=env_id,
                entry_point="lerobot_lvtg.sim.env:LVTGSimEnv",
                kwargs={"task": name},
                max_episode_steps=steps,
            )

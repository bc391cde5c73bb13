"""`EnvConfig` of the simulated LVTG benchmark, registered with LeRobot as ``--env.type=lvtg_sim``.

    lerobot-eval --env.type=lvtg_sim --env.task=fragile_grasp --policy.path=<ckpt>/pretrained_model \\
        --eval.n_episodes=50 --eval.batch_size=1 --policy.device=cpu

This module is imported when `lerobot_lvtg` is imported, so it stays cheap: MuJoCo and the env module
are imported only in `create_envs` (each `AsyncVectorEnv` worker then builds its own renderer lazily).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT
from lerobot_lvtg.sim.constants import (
    GYM_NAMESPACE,
    SIM_FPS,
    SIM_TASK_EPISODE_LENGTH,
    TACTILE_RAW_SIZE,
    TACTILE_ROI_SIZE,
    check_env_options,
    check_task,
    register_gym_envs,
)

# Registered here, at plugin import, so `gym.make("gym_lvtg_sim/<task>")` works as for LeRobot's own sims.
register_gym_envs()


@EnvConfig.register_subclass("lvtg_sim")
@dataclass
class LVTGSimEnvConfig(EnvConfig):
    """The simulated LVTG tasks (`lerobot_lvtg.sim.tasks`).

    Args:
        task: "fragile_grasp", "wipe" or "pour".
        fps: Control rate; fixed by the simulator (25 Hz).
        episode_length: Truncation horizon in steps (None: the task's own).
        obs_type: "pixels_agent_pos" (front RGB + both tactile frames + joint state) or "agent_pos".
        image_size: Height = width of the front (and wrist) RGB camera.
        tactile: "rectified" (48x64 gel patch, calibrated with the sim fingers' calibration) or "raw"
            (the 96x128 finger camera frame; rectify it in the policy preprocessor).
        wrist: Also render a wrist camera (`observation.images.wrist`).
        render_mode: Gym render mode ("rgb_array": the front camera, for LeRobot's eval videos).
    """

    task: str | None = "fragile_grasp"
    fps: int = SIM_FPS
    episode_length: int | None = None
    obs_type: str = "pixels_agent_pos"
    image_size: int = 96
    tactile: str = "rectified"
    wrist: bool = False
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(4,))}
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "pixels/front": f"{OBS_IMAGES}.front",
            "pixels/wrist": f"{OBS_IMAGES}.wrist",
            f"pixels/{TACTILE_LEFT}": f"{OBS_IMAGES}.{TACTILE_LEFT}",
            f"pixels/{TACTILE_RIGHT}": f"{OBS_IMAGES}.{TACTILE_RIGHT}",
        }
    )

    def __post_init__(self):
        check_task(self.task)
        if self.fps != SIM_FPS:
            raise ValueError(f"`fps` of lvtg_sim is fixed by the simulator at {SIM_FPS}, got {self.fps}")
        check_env_options(self.obs_type, self.tactile, self.image_size, self.episode_length)
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(4,))
        if self.obs_type == "pixels_agent_pos":
            s = self.image_size
            tw, th = TACTILE_ROI_SIZE if self.tactile == "rectified" else TACTILE_RAW_SIZE
            self.features["pixels/front"] = PolicyFeature(type=FeatureType.VISUAL, shape=(s, s, 3))
            if self.wrist:
                self.features["pixels/wrist"] = PolicyFeature(type=FeatureType.VISUAL, shape=(s, s, 3))
            for cam in (TACTILE_LEFT, TACTILE_RIGHT):
                self.features[f"pixels/{cam}"] = PolicyFeature(type=FeatureType.VISUAL, shape=(th, tw, 3))

    @property
    def max_steps(self) -> int:
        return self.episode_length or SIM_TASK_EPISODE_LENGTH[self.task]

    @property
    def gym_kwargs(self) -> dict:
        return {
            "obs_type": self.obs_type,
            "image_size": self.image_size,
            "tactile": self.tactile,
            "wrist": self.wrist,
            "render_mode": self.render_mode,
            "episode_length": self.max_steps,
            "max_episode_steps": self.max_steps,
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        """Build the vector env LeRobot's way (`EnvConfig.create_envs`), with a module-level factory.

        The base class's factory calls `gym.make(gym_id)` in each worker; an `AsyncVectorEnv` worker
        (forkserver) is a fresh process where our gym ids are not registered yet, so the factory registers
        them itself (importing MuJoCo there, not here).
        """
        import gymnasium as gym

        env_cls = gym.vector.AsyncVectorEnv if (use_async_envs and n_envs > 1) else gym.vector.SyncVectorEnv
        factory = partial(make_gym_env, self.task, self.disable_env_checker, self.gym_kwargs)
        extra = {"context": "forkserver"} if env_cls is gym.vector.AsyncVectorEnv else {}
        from gymnasium.vector import AutoresetMode

        vec = env_cls([factory for _ in range(n_envs)], autoreset_mode=AutoresetMode.SAME_STEP, **extra)
        return {self.type: {0: vec}}


def make_gym_env(task: str, disable_env_checker: bool, gym_kwargs: dict):
    """`gym.make("gym_lvtg_sim/<task>", **gym_kwargs)`; registers the ids first (each worker is a new process)."""
    import gymnasium as gym

    register_gym_envs()
    return gym.make(f"{GYM_NAMESPACE}/{task}", disable_env_checker=disable_env_checker, **gym_kwargs)

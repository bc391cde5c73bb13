"""The simulated LVTG robot (type ``lvtg_sim``) and the process-level registry it shares with its teleop."""

from __future__ import annotations

import threading

import numpy as np
from lerobot.robots.robot import Robot

from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig
from lerobot_lvtg.sim.configuration_lvtg_sim import STATE_NAMES

ACTION_KEYS = [f"{name}.pos" for name in STATE_NAMES]

# One sim per robot id in this process: the robot creates it, the teleoperator with the same id reads it.
_SIMS: dict[str, LVTGSimRobot] = {}
_LOCK = threading.Lock()


def sim_key(device_id: str | None) -> str:
    return device_id or "default"


def connected_sim(device_id: str | None) -> LVTGSimRobot:
    """The connected `lvtg_sim` robot registered under an id (raises a clear error if there is none)."""
    key = sim_key(device_id)
    with _LOCK:
        robot = _SIMS.get(key)
    if robot is None:
        raise RuntimeError(
            f"no connected lvtg_sim robot with id {key!r} in this process (known: {sorted(_SIMS)}); give "
            "--robot.type=lvtg_sim and --teleop.type=lvtg_sim_expert the same `id`"
        )
    return robot


class LVTGSimRobot(Robot):
    """A `Robot` whose hardware is an `LVTGSimEnv` (see `LVTGSimRobotConfig`)."""

    config_class = LVTGSimRobotConfig
    name = "lvtg_sim"

    def __init__(self, config: LVTGSimRobotConfig):
        super().__init__(config)
        self.config = config
        self.env = None
        self.episode = 0
        self.episode_done = False
        self.last_info: dict = {}
        self.episode_infos: list[dict] = []
        self._obs = None
        # The sim renders its cameras itself; `lerobot-record` only counts them (lerobot_record.py L447,
        # image-writer threads per camera). Name -> frame shape (h, w, 3).
        self.cameras: dict[str, tuple[int, int, int]] = self._camera_shapes

    @property
    def _camera_shapes(self) -> dict[str, tuple[int, int, int]]:
        from lerobot_lvtg.sim.configuration_lvtg_sim import TACTILE_RAW_SIZE, TACTILE_ROI_SIZE

        s = self.config.image_size
        tw, th = TACTILE_ROI_SIZE if self.config.tactile == "rectified" else TACTILE_RAW_SIZE
        cams = {"front": (s, s, 3)}
        if self.config.wrist:
            cams["wrist"] = (s, s, 3)
        cams.update(tactile_left=(th, tw, 3), tactile_right=(th, tw, 3))
        return cams

    @property
    def observation_features(self) -> dict:
        return {**dict.fromkeys(ACTION_KEYS, float), **self._camera_shapes}

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(ACTION_KEYS, float)

    @property
    def is_connected(self) -> bool:
        return self.env is not None

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """Nothing to calibrate: the sim fingers ship their tactile calibration."""

    def configure(self) -> None:
        """Nothing to configure."""

    def connect(self, calibrate: bool = True) -> None:
        from lerobot_lvtg.sim.env import LVTGSimEnv

        key = sim_key(self.config.id)
        with _LOCK:
            if key in _SIMS:
                raise RuntimeError(f"an lvtg_sim robot with id {key!r} is already connected in this process")
            _SIMS[key] = self
        try:
            self.env = LVTGSimEnv(
                task=self.config.task, image_size=self.config.image_size, tactile=self.config.tactile,
                wrist=self.config.wrist,
            )  # fmt: skip
            self._reset()
        except Exception:
            with _LOCK:
                _SIMS.pop(key, None)
            self.env = None
            raise

    def _reset(self) -> None:
        self._obs, self.last_info = self.env.reset(seed=self.config.seed + self.episode)
        self.episode_done = False

    def get_observation(self) -> dict:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        state = self._obs["agent_pos"]
        obs = {key: float(v) for key, v in zip(ACTION_KEYS, state, strict=True)}
        obs.update(self._obs["pixels"])
        return obs

    def send_action_reset(self) -> None:
        """Start the next episode now if the current one has ended (the teleop plans on the new one)."""
        if self.episode_done:
            self.episode += 1
            self._reset()

    def send_action(self, action: dict) -> dict:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        missing = [k for k in ACTION_KEYS if k not in action]
        if missing:
            raise ValueError(f"{self}: action is missing {missing} (expected keys {ACTION_KEYS})")
        self.send_action_reset()
        target = np.array([float(action[k]) for k in ACTION_KEYS], np.float32)
        self._obs, _, terminated, truncated, self.last_info = self.env.step(target)
        if terminated or truncated:
            self.episode_done = True
            self.episode_infos.append({"episode": self.episode, **self.last_info})
        return {k: float(v) for k, v in zip(ACTION_KEYS, target, strict=True)}

    def disconnect(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
        with _LOCK:
            if _SIMS.get(sim_key(self.config.id)) is self:
                _SIMS.pop(sim_key(self.config.id))

"""The simulated LVTG robot (type ``lvtg_sim``) and the process-level registry it shares with its teleop."""

from __future__ import annotations

import json
import logging
import threading

import cv2
import numpy as np
from lerobot.cameras.camera import Camera
from lerobot.cameras.utils import make_cameras_from_configs
from lerobot.robots.robot import Robot

from lerobot_lvtg.cameras.lvtg.configuration_lvtg import parse_push_path
from lerobot_lvtg.cameras.lvtg.push_source import PushChannel, open_push_channels
from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig
from lerobot_lvtg.sim.constants import STATE_NAMES, TACTILE_RAW_SIZE

logger = logging.getLogger(__name__)

ACTION_KEYS = [f"{name}.pos" for name in STATE_NAMES]
# How long a camera's read thread waits for the sim's next frame before that read fails: longer than any
# pause of `lerobot-record` between steps (saving an episode, the reset phase).
PUSH_TIMEOUT_S = 60.0
# How long `get_observation` waits for a camera to process the frame just pushed (well under 1 ms of work).
READ_TIMEOUT_MS = 5000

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
            "--robot.type=lvtg_sim and --teleop.type=lvtg_sim_scripted the same `id`"
        )
    return robot


class LVTGSimRobot(Robot):
    """A `Robot` whose hardware is an `LVTGSimEnv` (see `LVTGSimRobotConfig`).

    The tactile fingers are `LVTGCamera`s fed through push channels: after every reset / step the robot
    pushes each finger's raw frame (BGR, as a device delivers it) and `get_observation()` waits for the
    camera to return that frame processed, so observation t always carries frame t (one frame in flight per
    camera, checked by its capture time). The front / wrist RGB frames come from the sim directly.
    """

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
        # Real camera objects (`lerobot-record` counts them for its image writers, `lerobot_record.record`).
        self.cameras: dict[str, Camera] = make_cameras_from_configs(config.cameras)
        self._channels: dict[str, PushChannel] = {}
        self._pending: dict[str, float] = {}  # camera -> push time of the frame not read back yet
        self._tactile: dict[str, np.ndarray] = {}  # camera -> its latest processed frame

    @property
    def _camera_shapes(self) -> dict[str, tuple[int, int, int]]:
        s = self.config.image_size
        cams = {"front": (s, s, 3)}
        if self.config.wrist:
            cams["wrist"] = (s, s, 3)
        # The cameras report the size of the frames they return (the calibration's ROI unless output=raw).
        cams.update({name: (cam.height, cam.width, 3) for name, cam in self.cameras.items()})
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
        """Build the sim, open the fingers' push channels, push the first frames, connect the cameras.

        The cameras connect with `warmup=False`: the sim makes a frame only when it steps, so there is no
        stream to warm up on or to measure drift from.
        """
        from lerobot_lvtg.sim.env import LVTGSimEnv

        key = sim_key(self.config.id)
        with _LOCK:
            if key in _SIMS:
                raise RuntimeError(f"an lvtg_sim robot with id {key!r} is already connected in this process")
            _SIMS[key] = self
        try:
            w, h = TACTILE_RAW_SIZE
            names = [parse_push_path(cam.config.index_or_path) for cam in self.cameras.values()]
            channels = open_push_channels(names, width=w, height=h, timeout_s=PUSH_TIMEOUT_S)
            self._channels = dict(zip(self.cameras, channels, strict=True))
            # RAW tactile frames: the cameras rectify / enhance them.
            self.env = LVTGSimEnv(
                task=self.config.task, image_size=self.config.image_size, tactile="raw",
                wrist=self.config.wrist, episode_length=self.config.episode_length,
            )  # fmt: skip
            self._reset()
            for cam in self.cameras.values():
                cam.connect(warmup=False)
        except BaseException:
            self._release()
            raise

    def _release(self) -> None:
        for cam in self.cameras.values():
            if cam.is_connected or getattr(cam, "thread", None) is not None:
                try:
                    cam.disconnect()
                except Exception:
                    logger.exception(f"{self}: failed to disconnect {cam}")
        for channel in self._channels.values():
            channel.close()
        self._channels, self._pending, self._tactile = {}, {}, {}
        if self.env is not None:
            self.env.close()
            self.env = None
        with _LOCK:
            if _SIMS.get(sim_key(self.config.id)) is self:
                _SIMS.pop(sim_key(self.config.id))

    def _set_obs(self, obs: dict) -> None:
        """Keep the sim's state and RGB frames; push the raw tactile frames to the cameras."""
        self._obs = obs
        for name, channel in self._channels.items():
            if name in self._pending:  # one frame in flight per camera: collect the previous one first
                self._collect(name)
            raw_rgb = obs["pixels"][name]
            self._pending[name] = channel.push(cv2.cvtColor(raw_rgb, cv2.COLOR_RGB2BGR))

    def _collect(self, name: str) -> None:
        """Wait for the camera to return the pushed frame (processed in its read thread)."""
        cam = self.cameras[name]
        frame = cam.async_read(timeout_ms=READ_TIMEOUT_MS)
        _, captured_t = cam.read_latest_with_timestamp(max_age_ms=READ_TIMEOUT_MS)
        if captured_t != self._pending[name]:  # not the frame just pushed: a stale one
            raise RuntimeError(f"{self}: {cam} returned a frame other than the one the sim pushed last")
        self._tactile[name] = frame
        del self._pending[name]

    @property
    def episode_seed(self) -> int:
        """The env seed of the current episode (`config.seed` + episode index)."""
        return self.config.seed + self.episode

    def _reset(self) -> None:
        obs, self.last_info = self.env.reset(seed=self.episode_seed)
        self._set_obs(obs)
        self.episode_done = False

    def get_observation(self) -> dict:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        for name in list(self._pending):
            self._collect(name)
        state = self._obs["agent_pos"]
        obs = {key: float(v) for key, v in zip(ACTION_KEYS, state, strict=True)}
        pixels = self._obs["pixels"]
        obs["front"] = pixels["front"]
        if self.config.wrist:
            obs["wrist"] = pixels["wrist"]
        obs.update(self._tactile)
        return obs

    def send_action_reset(self) -> None:
        """Start the next episode if the current one has ended."""
        if self.episode_done:
            self.episode += 1
            self._reset()

    def send_action(self, action: dict) -> dict:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        missing = [k for k in ACTION_KEYS if k not in action]
        if missing:
            raise ValueError(f"{self}: action is missing {missing} (expected keys {ACTION_KEYS})")
        target = np.array([float(action[k]) for k in ACTION_KEYS], np.float32)
        obs, _, terminated, truncated, self.last_info = self.env.step(target)
        self._set_obs(obs)
        if terminated or truncated:
            self.episode_done = True
            outcome = {
                "episode": self.episode,
                "seed": self.episode_seed,
                **self.last_info,
                "state": [float(v) for v in self._obs["agent_pos"]],
            }
            self.episode_infos.append(outcome)
            # The only report of `lerobot-rollout --strategy.type=base`, which records nothing.
            logger.info("lvtg_sim episode ended: %s", json.dumps(outcome))
            # Reset now, not on the next action: LeRobot's loops read the observation before asking the
            # policy or teleop (`lerobot_record.record_loop`, the episodic rollout strategy's loop), so
            # the next action is chosen on, and recorded with, the new episode's first frame.
            self.send_action_reset()
        return {k: float(v) for k, v in zip(ACTION_KEYS, target, strict=True)}

    def disconnect(self) -> None:
        self._release()

"""`LVTGSimEnv`: the gymnasium env of the simulated LVTG benchmark (ids ``gym_lvtg_sim/<task>``).

Observations follow what `lerobot-eval` expects (`lerobot/envs/utils.py::preprocess_observation`):
``{"pixels": {"front", "tactile_left", "tactile_right"[, "wrist"]}: HWC uint8, "agent_pos": float32 (4,)}``
where ``agent_pos`` is the joint state (hand x, y, z and the gripper *motor* opening: the fingers'
deflection under load is not measured, so grip force is not readable from proprioception). Actions are
absolute joint targets ``[x, y, z, grip]``. Tactile frames are the simulated fingers' raw camera frames
rectified with the shipped sim calibration (``tactile="rectified"``, the LVTG camera's default output) or
the raw frames themselves (``tactile="raw"``).

``info`` carries the episode events: ``is_success``, ``slip`` / ``damage`` (an event this step),
``slip_count`` / ``damage_count`` (so far), ``failure`` (the reason once failed).

Renderers are created on the first observation, so each process of LeRobot's `AsyncVectorEnv`
(forkserver) builds its own OpenGL context.
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT
from lerobot_lvtg.sim.constants import SIM_FPS, check_env_options
from lerobot_lvtg.sim.physics import Physics
from lerobot_lvtg.sim.scene import TACTILE_CAMERA_DEPTH
from lerobot_lvtg.sim.tasks import SimTask, task_class

# System packages that provide the software OpenGL MuJoCo renders with, per MUJOCO_GL backend.
GL_PACKAGES = {"osmesa": "libosmesa6", "egl": "libegl1 libgl1-mesa-dri", "glfw": "libglfw3"}


def check_rendering_backend() -> str:
    """Return the MUJOCO_GL backend, raising a clear error naming the Debian package(s) when it is not usable.

    `lerobot_lvtg.sim.physics` sets MUJOCO_GL before MuJoCo is imported when the user has not.
    """
    backend = os.environ.get("MUJOCO_GL", "")
    if backend not in GL_PACKAGES:
        raise RuntimeError(
            f"MUJOCO_GL={backend!r}: set MUJOCO_GL=osmesa (Debian package libosmesa6) or MUJOCO_GL=egl "
            "(libegl1 libgl1-mesa-dri) for headless rendering of the lvtg_sim env"
        )
    try:
        import mujoco.rendering  # noqa: F401

        if backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.glfw import GLContext
        GLContext(8, 8).free()
    except Exception as e:  # the import of PyOpenGL's platform or the context creation failed
        raise RuntimeError(
            f"MuJoCo cannot render with MUJOCO_GL={backend}: {type(e).__name__}: {e}. Install the system "
            f"package(s) `{GL_PACKAGES[backend]}` (e.g. `apt-get install -y {GL_PACKAGES[backend]}`)"
        ) from e
    return backend


class LVTGSimEnv(gym.Env):
    """One simulated LVTG task.

    Args:
        task: One of `lerobot_lvtg.sim.constants.SIM_TASKS` ("fragile_grasp", "wipe", "pour").
        obs_type: "pixels_agent_pos" (cameras + joint state) or "agent_pos" (joint state only, no rendering;
            for fast expert/baseline evaluation).
        image_size: Height = width of the front (and wrist) RGB camera.
        tactile: "rectified" (calibrated gel patch, 48x64) or "raw" (the finger camera frame, 96x128).
        wrist: Also render a wrist camera.
        episode_length: Truncation horizon in steps (default: the task's).
        render_mode: "rgb_array" (`render()` returns the front camera).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": SIM_FPS}

    def __init__(
        self,
        task: str = "fragile_grasp",
        obs_type: str = "pixels_agent_pos",
        image_size: int = 96,
        tactile: str = "rectified",
        wrist: bool = False,
        episode_length: int | None = None,
        render_mode: str = "rgb_array",
    ):
        super().__init__()
        check_env_options(obs_type, tactile, image_size, episode_length)
        cls = task_class(task)
        self.task_name = task
        self.obs_type = obs_type
        self.image_size = int(image_size)
        self.tactile = tactile
        self.wrist = bool(wrist)
        self.render_mode = render_mode
        self.physics = Physics(cls.object_spec, plate=cls.plate, wrist=self.wrist)
        self.sim_task: SimTask = cls(self.physics)
        self.task = task  # LeRobot reads `task` / `task_description` from envs
        self._max_episode_steps = int(episode_length or cls.max_steps)
        self.task_description = cls.description
        self._renderers = None
        self._fingers = None
        self._noise_rng = np.random.default_rng(0)

        m = self.physics.model
        lo = m.actuator_ctrlrange[[0, 1, 2, 3], 0].astype(np.float32)
        hi = m.actuator_ctrlrange[[0, 1, 2, 3], 1].astype(np.float32)
        self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        state_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        if obs_type == "agent_pos":
            self.observation_space = spaces.Dict({"agent_pos": state_space})
        else:
            self.observation_space = spaces.Dict(
                {"pixels": spaces.Dict(self.camera_spaces()), "agent_pos": state_space}
            )

    def camera_spaces(self) -> dict[str, spaces.Box]:
        """Image spaces of every camera, HWC uint8."""
        from lerobot_lvtg.sim.fingers import RAW_SIZE, ROI_SIZE

        s = self.image_size
        tw, th = ROI_SIZE if self.tactile == "rectified" else RAW_SIZE
        cams = {"front": (s, s, 3)}
        if self.wrist:
            cams["wrist"] = (s, s, 3)
        cams[TACTILE_LEFT] = (th, tw, 3)
        cams[TACTILE_RIGHT] = (th, tw, 3)
        return {k: spaces.Box(0, 255, shape=v, dtype=np.uint8) for k, v in cams.items()}

    # Rendering -------------------------------------------------------------------------------------

    def _ensure_renderers(self) -> None:
        if self._renderers is not None:
            return
        import mujoco

        from lerobot_lvtg.sim.fingers import FINGERS, ROI_SIZE, FingerCamera, sim_finger_calibration
        from lerobot_lvtg.tactile.rectify import TactileRectifier

        check_rendering_backend()
        m = self.physics.model
        rgb = mujoco.Renderer(m, self.image_size, self.image_size)
        depth = mujoco.Renderer(m, ROI_SIZE[1], ROI_SIZE[0])
        depth.enable_depth_rendering()
        option = mujoco.MjvOption()
        option.geomgroup[:] = 0
        option.geomgroup[0] = 1  # the world only: the finger (group 1) and the pad (group 2) are hidden
        self._tactile_option = option
        self._renderers = {"rgb": rgb, "depth": depth}
        self._fingers = [FingerCamera(f) for f in FINGERS]
        self._rectifiers = [TactileRectifier(sim_finger_calibration(f)) for f in FINGERS]

    def _tactile_frames(self) -> list[np.ndarray]:
        from lerobot_lvtg.sim.fingers import indentation_map

        p = self.physics
        touch = p.touch()
        out = []
        depth_r = self._renderers["depth"]
        for side in range(2):
            depth_r.update_scene(p.data, camera=p.tactile_cam[side], scene_option=self._tactile_option)
            depth = depth_r.render()
            ind = indentation_map(depth, float(touch.normal[side]), float(touch.shear_down[side]),
                                  TACTILE_CAMERA_DEPTH)  # fmt: skip
            raw = self._fingers[side].render_raw(ind, self._noise_rng)
            out.append(self._rectifiers[side](raw) if self.tactile == "rectified" else raw)
        return out

    def _camera(self, name: str) -> np.ndarray:
        r = self._renderers["rgb"]
        r.update_scene(self.physics.data, camera=name)
        return r.render().copy()

    def _observation(self) -> dict:
        obs = {"agent_pos": self.physics.agent_pos()}
        if self.obs_type == "pixels_agent_pos":
            self._ensure_renderers()
            pixels = {"front": self._camera("front")}
            if self.wrist:
                pixels["wrist"] = self._camera("wrist")
            left, right = self._tactile_frames()
            pixels[TACTILE_LEFT] = left
            pixels[TACTILE_RIGHT] = right
            obs["pixels"] = pixels
        return obs

    def render(self) -> np.ndarray:
        self._ensure_renderers()
        return self._camera("front")

    # Gym API ---------------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; `options={"params": {...}}` fixes the hidden parameters (tests, replays)."""
        super().reset(seed=seed)
        params = (options or {}).get("params")
        self.sim_task.reset(self.np_random, params)
        self._noise_rng = np.random.default_rng(int(self.np_random.integers(2**63)))
        self._done = False
        return self._observation(), self._info(None)

    def _info(self, events) -> dict:
        s = self.sim_task.state
        info = {
            "is_success": bool(events is not None and events.success),
            "slip": bool(events is not None and events.slip),
            "damage": bool(events is not None and events.damage),
            "slip_count": int(s.slip_count),
            "damage_count": int(s.damage_count),
            "failure": events.reason if events is not None and events.failed else "",
            "step": int(s.step),
        }
        return info

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (4,):
            raise ValueError(f"lvtg_sim action must have 4 values [x, y, z, grip], got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"lvtg_sim action must be finite, got {action.tolist()}")
        self.sim_task.before_step()
        self.physics.step(action, self.sim_task.substep)
        self.sim_task.state.step += 1
        events = self.sim_task.evaluate()
        terminated = bool(events.success or events.failed)
        truncated = self.sim_task.state.step >= self._max_episode_steps and not terminated
        reward = 1.0 if events.success else 0.0
        return self._observation(), reward, terminated, truncated, self._info(events)

    def close(self) -> None:
        if self._renderers is not None:
            for r in self._renderers.values():
                r.close()
            self._renderers = None


__all__ = ["LVTGSimEnv", "check_rendering_backend"]

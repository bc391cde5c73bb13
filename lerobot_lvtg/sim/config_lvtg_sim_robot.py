"""Config of the simulated LVTG robot (``--robot.type=lvtg_sim``); the robot class is `lvtg_sim_robot.py`."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.cameras.configs import CameraConfig, Cv2Rotation
from lerobot.robots.config import RobotConfig

from lerobot_lvtg.cameras.lvtg.configuration_lvtg import LVTGCameraConfig, TactileOutput
from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT
from lerobot_lvtg.sim.constants import (
    SIM_CALIBRATION_DIR,
    SIM_FPS,
    SIM_TASK_EPISODE_LENGTH,
    TACTILE_RAW_SIZE,
)

# Camera name -> the sim finger whose raw frames feed it.
SIM_FINGER_CAMERAS = {TACTILE_LEFT: "left", TACTILE_RIGHT: "right"}


def sim_tactile_camera(finger: str, output: str = TactileOutput.RECTIFIED.value) -> LVTGCameraConfig:
    """The `lvtg` camera of one sim finger: pushed raw 128x96 frames, the finger's shipped calibration.

    No warm-up and no drift check: the sim produces a frame only when it steps (and its gel does not age).
    """
    w, h = TACTILE_RAW_SIZE
    return LVTGCameraConfig(
        index_or_path=f"push://lvtg_sim/tactile_{finger}", fps=SIM_FPS, width=w, height=h,
        calibration_path=SIM_CALIBRATION_DIR / f"{finger}.json", output=output, warmup_s=0,
        drift_threshold=None,
    )  # fmt: skip


def sim_tactile_cameras(output: str = TactileOutput.RECTIFIED.value) -> dict[str, LVTGCameraConfig]:
    """Both sim fingers as `lvtg` cameras (`tactile_left`, `tactile_right`) with the given `output`."""
    return {name: sim_tactile_camera(finger, output) for name, finger in SIM_FINGER_CAMERAS.items()}


@RobotConfig.register_subclass("lvtg_sim")
@dataclass
class LVTGSimRobotConfig(RobotConfig):
    """A simulated LVTG gripper on an x/y/z stage, for stock `lerobot-record` / `lerobot-rollout`.

    The robot owns one `LVTGSimEnv` in a process-level registry keyed by its `id`; the `lvtg_sim_scripted`
    teleoperator with the same `id` drives it, or a policy (`lerobot-rollout --policy.path=...`). Each
    `send_action` advances the sim one 25 Hz step; when an episode ends (success, failure or the horizon)
    the robot logs its outcome and starts the next one (next seed) at once, so the next observation is the
    new episode's first frame.

    The tactile fingers are real `lvtg` cameras (`LVTGCamera`, the code path of a real finger): the sim
    renders each finger's RAW 128x96 frame and pushes it in-process to the camera named in `cameras`
    (``index_or_path: push://...``), whose read thread applies the calibration loaded from
    `calibration_path` and the chosen `output`. The front (and wrist) RGB cameras are not LVTG fingers:
    the sim renders them itself (`image_size`, `wrist`), so they are not in `cameras`.

    To change the tactile representation, give the whole `cameras` dict (draccus replaces dicts; nested
    keys such as ``--robot.cameras.tactile_left.output`` are not accepted):

        --robot.cameras="{tactile_left: {type: lvtg, index_or_path: push://lvtg_sim/tactile_left,
            width: 128, height: 96, fps: 25, output: enhanced,
            calibration_path: lerobot_lvtg/sim/assets/calibration/left.json}, tactile_right: {...}}"

    The cameras connect with `warmup=False` (the sim makes a frame only when it steps), so their
    `warmup_s` and drift check do not apply.

    Args:
        task: "fragile_grasp", "wipe" or "pour".
        seed: Seed of the first episode (episode i uses seed + i).
        image_size: Height = width of the front (and wrist) RGB camera.
        wrist: Also render a wrist camera.
        episode_length: Truncation horizon in steps (None: the task's own), as `--env.episode_length`.
        cameras: The tactile fingers, `tactile_left` and/or `tactile_right`, each an `lvtg` camera with a
            ``push://<name>`` source (distinct names), 128x96 at 25 fps, no rotation. Default: both, with
            the shipped sim calibrations (`lerobot_lvtg/sim/assets/calibration/`) and `output="rectified"`
            (48x64 frames; "raw" gives 96x128, "enhanced" the contact channels at 48x64).
    """

    task: str = "fragile_grasp"
    seed: int = 0
    image_size: int = 96
    wrist: bool = False
    episode_length: int | None = None
    cameras: dict[str, CameraConfig] = field(default_factory=sim_tactile_cameras)

    def __post_init__(self):
        super().__post_init__()
        if self.task not in SIM_TASK_EPISODE_LENGTH:
            raise ValueError(f"`task` must be one of {sorted(SIM_TASK_EPISODE_LENGTH)}, got {self.task!r}")
        if self.episode_length is not None and self.episode_length < 1:
            raise ValueError(f"`episode_length` must be positive, got {self.episode_length}")
        channels: dict[str, str] = {}
        for name, cam in self.cameras.items():
            where = f"`cameras.{name}`"
            if name not in SIM_FINGER_CAMERAS:
                raise ValueError(
                    f"{where}: the sim's fingers are {list(SIM_FINGER_CAMERAS)}; the front/wrist RGB cameras "
                    "are rendered by the sim (`image_size`, `wrist`), not configured in `cameras`"
                )
            if not isinstance(cam, LVTGCameraConfig) or cam.source_kind != "push":
                raise ValueError(
                    f"{where} must be an `lvtg` camera with index_or_path 'push://<name>' (the sim pushes "
                    f"its frames in-process), got type {cam.type!r} with index_or_path "
                    f"{getattr(cam, 'index_or_path', None)!r}"
                )
            if (cam.width, cam.height) != TACTILE_RAW_SIZE or cam.fps != SIM_FPS:
                raise ValueError(
                    f"{where}: the sim fingers push {TACTILE_RAW_SIZE[0]}x{TACTILE_RAW_SIZE[1]} frames at "
                    f"{SIM_FPS} fps: set width={TACTILE_RAW_SIZE[0]}, height={TACTILE_RAW_SIZE[1]}, "
                    f"fps={SIM_FPS} (got {cam.width}x{cam.height} at {cam.fps})"
                )
            if cam.rotation != Cv2Rotation.NO_ROTATION:
                raise ValueError(f"{where}: `rotation` must be 0 for a sim finger, got {cam.rotation}")
            if cam.index_or_path in channels:
                raise ValueError(
                    f"{where} and `cameras.{channels[cam.index_or_path]}` use the same source "
                    f"{cam.index_or_path}"
                )
            channels[cam.index_or_path] = name

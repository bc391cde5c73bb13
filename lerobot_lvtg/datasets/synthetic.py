"""A small synthetic LVTG-style `LeRobotDataset` v3: the embedded default for the demo and the tests.

Each episode is a reach-and-grasp of an object whose lateral position `u` is hidden per episode:

* `observation.images.front` (RGB, stored as video): the object as a coloured square at a position given
  by `u`, and the two gripper fingers as bars whose gap follows the gripper opening.
* `observation.images.tactile_left` / `tactile_right` (rectified gel frames, stored losslessly as PNG): a
  dark gel lit from the bottom edge (brightness grows as exp(alpha * y / H), the LED gradient that the
  enhancement's attenuation mask W(y) removes) with sensor noise; once the gripper has closed on the
  object a pressed blob darkens the gel at a position given by `u`, deeper the tighter the grip.
* `observation.state` and `action`: 7 floats (6 joints + gripper), actions are absolute joint targets
  (the next state), as on the paper's robots.

Touch and vision therefore share the hidden `u` and the grasp phase, which is what the contrastive
encoder has to discover, and the contact signal is a few tens of grey levels, like a real gel.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT
from lerobot_lvtg.utils.scheduling import demote_realtime_threads

FRONT_KEY = f"{OBS_IMAGES}.front"
TACTILE_LEFT_KEY = f"{OBS_IMAGES}.{TACTILE_LEFT}"
TACTILE_RIGHT_KEY = f"{OBS_IMAGES}.{TACTILE_RIGHT}"
JOINT_NAMES = ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "gripper"]


@dataclass
class SyntheticLVTGSpec:
    """Shape and content of the synthetic dataset.

    Args:
        num_episodes: Number of episodes.
        episode_length: Frames per episode.
        fps: Frame rate written to the dataset metadata.
        rgb_size: (height, width) of the front RGB camera.
        tactile_size: (height, width) of each rectified tactile frame (deliberately not the RGB size).
        led_alpha: Decay rate of the bottom-LED gradient; the enhancement's alpha should recover it.
        gel_level: Grey level of the gel at the top row, before the LED gradient.
        press_depth: Grey levels a full press removes at the blob centre.
        noise_std: Sensor noise, grey levels.
        seed: Seed of everything random.
    """

    num_episodes: int = 6
    episode_length: int = 40
    fps: int = 30
    rgb_size: tuple[int, int] = (64, 64)
    tactile_size: tuple[int, int] = (48, 64)
    led_alpha: float = 0.8
    gel_level: float = 60.0
    press_depth: float = 45.0
    noise_std: float = 1.5
    seed: int = 0


def tactile_reference(spec: SyntheticLVTGSpec, finger: int = 0) -> np.ndarray:
    """The noise-free no-contact gel image of one finger, uint8 (H, W, 3)."""
    h, w = spec.tactile_size
    y = np.arange(h, dtype=np.float64)[:, None]
    x = np.arange(w, dtype=np.float64)[None, :]
    led = spec.gel_level * np.exp(spec.led_alpha * y / h)
    # A faint fixed texture (the gel's pigment) so that the reference is not a pure gradient.
    texture = 3.0 * np.sin(0.9 * x + 1.7 * finger) * np.cos(0.7 * y)
    grey = np.clip(led + texture, 0, 255)
    tint = np.array([1.0, 0.97, 0.92])  # LEDs are cold white; the gel shifts it slightly.
    return np.clip(grey[..., None] * tint, 0, 255).astype(np.uint8) * np.ones((1, 1, 3), np.uint8)


def _episode_plan(rng: np.random.Generator, spec: SyntheticLVTGSpec) -> dict[str, np.ndarray | float]:
    """Hidden per-episode parameters and the joint trajectory (T+1, 7); the last row only feeds `action`."""
    t = np.linspace(0.0, 1.0, spec.episode_length + 1)
    u = rng.uniform(-1.0, 1.0)
    close_at = rng.uniform(0.35, 0.55)
    squeeze = rng.uniform(0.6, 1.0)
    phases = rng.uniform(0, 2 * np.pi, size=6)
    joints = np.stack(
        [0.3 * u * np.minimum(t / close_at, 1.0) + 0.05 * np.sin(2 * np.pi * t + p) for p in phases], axis=1
    )
    joints[:, 1] += -0.4 * np.clip((t - close_at) / (1 - close_at), 0, 1)  # lift after the grasp
    closing = np.clip((t - close_at) / 0.15, 0.0, 1.0)
    gripper = 1.0 - 0.8 * squeeze * closing  # 1 = open
    state = np.concatenate([joints, gripper[:, None]], axis=1).astype(np.float32)
    return {"u": u, "close_at": close_at, "squeeze": squeeze, "closing": closing, "state": state}


def _render_front(spec: SyntheticLVTGSpec, u: float, grip: float, arm_x: float) -> np.ndarray:
    h, w = spec.rgb_size
    img = np.full((h, w, 3), (90, 100, 110), np.uint8)
    img[int(0.75 * h) :, :] = (120, 110, 95)  # table
    ox = int(round((0.5 + 0.35 * u) * w))
    s = max(2, w // 10)
    img[int(0.75 * h) - s : int(0.75 * h), max(0, ox - s // 2) : ox + s // 2] = (200, 60, 40)
    gx = int(round((0.5 + 0.35 * arm_x) * w))
    gap = int(round(grip * 0.15 * w)) + s // 2
    bar_top, bar_bot = int(0.45 * h), int(0.75 * h)
    for cx in (gx - gap, gx + gap):
        img[bar_top:bar_bot, max(0, cx - 1) : max(0, cx + 2)] = (230, 230, 230)
    return img


def _render_tactile(
    spec: SyntheticLVTGSpec,
    reference: np.ndarray,
    rng: np.random.Generator,
    u: float,
    press: float,
    side: float,
) -> np.ndarray:
    h, w = spec.tactile_size
    frame = reference.astype(np.float64)
    if press > 0:
        cy, cx = 0.55 * h, (0.5 + side * 0.3 * u) * w
        yy, xx = np.mgrid[0:h, 0:w]
        radius = (0.12 + 0.1 * press) * min(h, w)
        blob = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * radius**2))
        frame -= spec.press_depth * press * blob[..., None]
    frame += rng.normal(0.0, spec.noise_std, size=frame.shape)
    return np.clip(np.rint(frame), 0, 255).astype(np.uint8)


def synthetic_features(spec: SyntheticLVTGSpec) -> dict[str, dict]:
    """The dataset's feature spec: RGB as video, tactile as lossless images."""
    th, tw = spec.tactile_size
    rh, rw = spec.rgb_size
    image_names = ["height", "width", "channels"]
    return {
        FRONT_KEY: {"dtype": "video", "shape": (rh, rw, 3), "names": image_names},
        TACTILE_LEFT_KEY: {"dtype": "image", "shape": (th, tw, 3), "names": image_names},
        TACTILE_RIGHT_KEY: {"dtype": "image", "shape": (th, tw, 3), "names": image_names},
        OBS_STATE: {"dtype": "float32", "shape": (7,), "names": JOINT_NAMES},
        ACTION: {"dtype": "float32", "shape": (7,), "names": JOINT_NAMES},
    }


def generate_episode(spec: SyntheticLVTGSpec, episode_index: int) -> dict[str, np.ndarray]:
    """Frames of one episode as arrays (T, ...), plus the hidden `u` and per-frame `contact` (0..1)."""
    rng = np.random.default_rng([spec.seed, episode_index])
    plan = _episode_plan(rng, spec)
    refs = [tactile_reference(spec, finger) for finger in (0, 1)]
    state = plan["state"]
    frames = {FRONT_KEY: [], TACTILE_LEFT_KEY: [], TACTILE_RIGHT_KEY: []}
    contact = np.clip((plan["closing"] - 0.5) / 0.5, 0, 1) * plan["squeeze"]
    for t in range(spec.episode_length):
        arm_x = state[t, 0] / 0.3
        frames[FRONT_KEY].append(_render_front(spec, plan["u"], float(state[t, 6]), arm_x))
        frames[TACTILE_LEFT_KEY].append(_render_tactile(spec, refs[0], rng, plan["u"], contact[t], 1.0))
        frames[TACTILE_RIGHT_KEY].append(_render_tactile(spec, refs[1], rng, plan["u"], contact[t], -1.0))
    out = {k: np.stack(v) for k, v in frames.items()}
    out[OBS_STATE] = state[:-1]
    out[ACTION] = state[1:]
    out["contact"] = contact[:-1].astype(np.float32)
    out["u"] = np.float32(plan["u"])
    return out


def build_synthetic_dataset(
    root: str | Path,
    spec: SyntheticLVTGSpec | None = None,
    repo_id: str = "local/lvtg_synthetic",
    task: str = "grasp the object and lift it",
):
    """Write the synthetic dataset to `root` (which must not exist) and return the `LeRobotDataset`.

    Uses LeRobot's own `create` / `add_frame` / `save_episode` / `finalize`, so the result is exactly what
    `lerobot-record` would have written for the same features.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    spec = spec or SyntheticLVTGSpec()
    dataset = LeRobotDataset.create(
        repo_id=repo_id,
        fps=spec.fps,
        features=synthetic_features(spec),
        root=root,
        robot_type="lvtg_synthetic",
        use_videos=True,
    )
    for ep in range(spec.num_episodes):
        episode = generate_episode(spec, ep)
        for t in range(spec.episode_length):
            frame = {key: episode[key][t] for key in synthetic_features(spec)}
            frame["task"] = task
            dataset.add_frame(frame)
        dataset.save_episode()
        demote_realtime_threads()  # the video encoder's real-time threads (`utils/scheduling.py`)
    dataset.finalize()
    store_synthetic_calibrations(dataset.root, spec)
    return dataset


def store_synthetic_calibrations(root: str | Path, spec: SyntheticLVTGSpec) -> None:
    """Store identity calibrations of both tactile cameras with the dataset, as a recording would.

    The frames are already rectified, so the calibration is the identity; the reference is the
    noise-free gel image and alpha is fitted from it like `lvtg-calibrate reference` does.
    """
    from lerobot_lvtg.datasets.tactile_calibration import save_dataset_calibrations
    from lerobot_lvtg.tactile.calibration import TactileCalibration
    from lerobot_lvtg.tactile.reference import fit_alpha

    h, w = spec.tactile_size
    calibrations = {}
    for finger, name in enumerate((TACTILE_LEFT, TACTILE_RIGHT)):
        reference = tactile_reference(spec, finger)
        calibrations[name] = TactileCalibration.identity((w, h), reference, alpha=fit_alpha(reference))
    save_dataset_calibrations(root, calibrations, representations=dict.fromkeys(calibrations, "rectified"))

"""Write a `LeRobotDataset` of scripted sim episodes directly, in parallel processes (`lvtg-sim-generate`).

`lerobot-record` paces itself in real time (fine for a smoke test with `--robot.type=lvtg_sim`); this
writes the same format as fast as the sim runs: worker processes simulate and render episodes, the parent
writes them with LeRobot's own `LeRobotDataset.create / add_frame / save_episode / finalize`. The front
camera is stored as video, the tactile frames losslessly as PNG images (AV1 would smear gel contact), and
the sim fingers' calibration is stored with the dataset (`meta/lvtg_calibration/`), as a recorded dataset
would carry its fingers' calibration. Per-episode outcomes and hidden parameters go to
`meta/lvtg_sim_episodes.jsonl`.

Example:
    ```shell
    lvtg-sim-generate --env.task=fragile_grasp --dataset.repo_id=local/lvtg_sim_fragile \\
        --dataset.root=data/lvtg_sim_fragile --dataset.num_episodes=200 --num_workers=2
    ```
"""

import json
import logging
import multiprocessing as mp
import os
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from lerobot.configs import parser
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from lerobot.utils.utils import init_logging

from lerobot_lvtg.sim.configuration_lvtg_sim import SIM_FPS, STATE_NAMES, LVTGSimEnvConfig


@dataclass
class GenerateDatasetConfig:
    repo_id: str = "local/lvtg_sim"  # dataset id written to the metadata
    root: str | None = None  # output folder (must not exist); default $HF_LEROBOT_HOME/<repo_id>
    num_episodes: int = 50
    video: bool = True  # RGB cameras as video (tactile frames are always lossless images)
    vcodec: str = "libsvtav1"  # RGB video codec (LeRobot's default)
    push_to_hub: bool = False


@dataclass
class SimGenerateConfig:
    env: LVTGSimEnvConfig = field(default_factory=LVTGSimEnvConfig)  # --env.task=..., --env.tactile=...
    dataset: GenerateDatasetConfig = field(default_factory=GenerateDatasetConfig)
    controller: str = "expert"  # "expert" (reads touch) or "blind" (fixed squeeze/depth baseline)
    blind_value: float | None = None  # the blind constant; None = tuned with `tune_blind` first
    seed: int = 0  # episode i uses seed + i
    num_workers: int = 2  # simulation processes (the parent writes)
    only_successful: bool = False  # drop failed episodes (the expert rarely fails)
    overwrite: bool = False  # delete an existing dataset root first

    def __post_init__(self):
        if self.controller not in ("expert", "blind"):
            raise ValueError(f"`controller` must be 'expert' or 'blind', got {self.controller!r}")
        if self.dataset.num_episodes < 1:
            raise ValueError(f"`dataset.num_episodes` must be positive, got {self.dataset.num_episodes}")
        if self.num_workers < 1:
            raise ValueError(f"`num_workers` must be >= 1, got {self.num_workers}")
        if self.env.obs_type != "pixels_agent_pos":
            raise ValueError("`env.obs_type` must be 'pixels_agent_pos' to write a dataset with images")


def dataset_features(env_cfg: LVTGSimEnvConfig, video: bool) -> dict:
    """LeRobot feature spec of a sim dataset (RGB video or image, tactile images, state, action)."""
    features = {
        OBS_STATE: {"dtype": "float32", "shape": (4,), "names": list(STATE_NAMES)},
        ACTION: {"dtype": "float32", "shape": (4,), "names": list(STATE_NAMES)},
    }
    for key, feat in env_cfg.features.items():
        if not key.startswith("pixels/"):
            continue
        cam = key.split("/", 1)[1]
        dtype = "image" if cam.startswith("tactile") or not video else "video"
        features[f"{OBS_IMAGES}.{cam}"] = {"dtype": dtype, "shape": tuple(feat.shape),
                                           "names": ["height", "width", "channels"]}  # fmt: skip
    return features


_WORKER_ENV = None  # one env per worker process


def _simulate(job: tuple[dict, str, int, float | None]):
    """Worker: simulate one episode and return its arrays (the env is built once per process)."""
    global _WORKER_ENV
    env_kwargs, controller, seed, blind_value = job
    from lerobot_lvtg.sim.env import LVTGSimEnv
    from lerobot_lvtg.sim.rollout import run_episode

    if _WORKER_ENV is None:
        _WORKER_ENV = LVTGSimEnv(**env_kwargs)
    return run_episode(_WORKER_ENV, controller, seed, blind_value, record=True)


def generate(cfg: SimGenerateConfig) -> Path:
    """Generate the dataset; returns its root."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import HF_LEROBOT_HOME
    from tqdm import tqdm

    from lerobot_lvtg.datasets.tactile_calibration import save_dataset_calibrations
    from lerobot_lvtg.sim.fingers import sim_finger_calibration
    from lerobot_lvtg.sim.rollout import tune_blind

    root = Path(cfg.dataset.root) if cfg.dataset.root else HF_LEROBOT_HOME / cfg.dataset.repo_id
    if root.exists():
        if not cfg.overwrite:
            raise FileExistsError(f"dataset root {root} already exists (pass --overwrite=true to replace it)")
        shutil.rmtree(root)
    blind_value = cfg.blind_value
    if cfg.controller == "blind" and blind_value is None:
        # Tune on seeds disjoint from the dataset's.
        blind_value, _ = tune_blind(cfg.env.task, range(cfg.seed + 10_000_000, cfg.seed + 10_000_030))
        logging.info("blind constant tuned: %s", blind_value)

    env_kwargs = {"task": cfg.env.task, **cfg.env.gym_kwargs}
    env_kwargs.pop("max_episode_steps")
    features = dataset_features(cfg.env, cfg.dataset.video)
    from lerobot_lvtg.sim.tasks import task_class

    description = task_class(cfg.env.task).description
    # Write into a temporary folder beside the target and rename at the end: a crash leaves no half dataset.
    tmp_root = root.with_name(f".{root.name}.tmp-{os.getpid()}")
    if tmp_root.exists():
        shutil.rmtree(tmp_root)
    tmp_root.parent.mkdir(parents=True, exist_ok=True)
    dataset = LeRobotDataset.create(
        repo_id=cfg.dataset.repo_id, fps=SIM_FPS, features=features, root=tmp_root, robot_type="lvtg_sim",
        use_videos=cfg.dataset.video, image_writer_threads=2,
    )  # fmt: skip
    jobs = [(env_kwargs, cfg.controller, cfg.seed + i, blind_value) for i in range(cfg.dataset.num_episodes)]
    outcomes = []
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(cfg.num_workers) if cfg.num_workers > 1 else None
    ok = False
    try:
        results = pool.imap(_simulate, jobs) if pool is not None else map(_simulate, jobs)
        for result, frames in tqdm(results, total=len(jobs), desc=f"lvtg_sim {cfg.env.task}", unit="ep"):
            if cfg.only_successful and not result.success:
                continue
            for t in range(len(frames[ACTION])):
                frame = {OBS_STATE: frames["agent_pos"][t], ACTION: frames[ACTION][t], "task": description}
                for cam, images in frames["pixels"].items():
                    frame[f"{OBS_IMAGES}.{cam}"] = images[t]
                dataset.add_frame(frame)
            dataset.save_episode()
            outcomes.append({"episode_index": len(outcomes), **asdict(result)})
        ok = True
    finally:
        if pool is not None:
            pool.terminate()
        dataset.finalize()
        if not ok:
            shutil.rmtree(tmp_root, ignore_errors=True)
    if not outcomes:
        shutil.rmtree(tmp_root)
        raise RuntimeError("no episode was kept (all failed and --only_successful=true)")
    cams = {f: sim_finger_calibration(f.split("_")[1]) for f in ("tactile_left", "tactile_right")}
    save_dataset_calibrations(tmp_root, cams, representations=dict.fromkeys(cams, cfg.env.tactile))
    lines = "".join(json.dumps(o) + "\n" for o in outcomes)
    (tmp_root / "meta" / "lvtg_sim_episodes.jsonl").write_text(lines)
    os.replace(tmp_root, root)
    rate = np.mean([o["success"] for o in outcomes])
    logging.info("wrote %d episodes to %s (controller %s, success rate %.2f)", len(outcomes), root,
                 cfg.controller, rate)  # fmt: skip
    if cfg.dataset.push_to_hub:
        LeRobotDataset(cfg.dataset.repo_id, root=root).push_to_hub()
    return root


@parser.wrap()
def main(cfg: SimGenerateConfig) -> None:
    init_logging()
    generate(cfg)


if __name__ == "__main__":
    main()

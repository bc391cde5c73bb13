"""Write a `LeRobotDataset` of scripted sim episodes directly, in parallel processes (`lvtg-sim-generate`).

`lerobot-record` paces itself in real time (fine for a smoke test with `--robot.type=lvtg_sim`); this
writes the same format as fast as the sim runs: each worker process simulates its share of the episodes and
writes them with LeRobot's own `LeRobotDataset.create / add_frame / save_episode / finalize` (so video and
PNG encoding run in parallel too), and LeRobot's `aggregate_datasets` merges the shards in seed order. The front
camera is stored as video, the tactile frames losslessly as PNG images (AV1 would smear gel contact), and
the sim fingers' calibration is stored with the dataset (`meta/lvtg_calibration/`), as a recorded dataset
would carry its fingers' calibration. Per-episode outcomes and hidden parameters go to
`meta/lvtg_sim_episodes.jsonl`. With `--action_noise_std`, the controller's commands are executed with
correlated noise while the dataset records the commands themselves: demonstrations of how to recover.

Example:
    ```shell
    lvtg-sim-generate --env.task=fragile_grasp --dataset.repo_id=local/lvtg_sim_fragile \\
        --dataset.root=data/lvtg_sim_fragile --dataset.num_episodes=200 --num_workers=2
    ```
"""

import json
import logging
import multiprocessing as mp
import queue
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from lerobot.configs import parser
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from lerobot.utils.utils import init_logging

from lerobot_lvtg.sim.action_noise import ActionNoise
from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig
from lerobot_lvtg.sim.constants import SIM_FPS, STATE_NAMES
from lerobot_lvtg.utils.errors import OutputExistsError, UsageError, command
from lerobot_lvtg.utils.io import StagedDir
from lerobot_lvtg.utils.paths import (
    is_lerobot_dataset,
    recover_interrupted_replace,
    remove_stale_temp_dirs,
    require_writable_dir,
)
from lerobot_lvtg.utils.scheduling import demote_realtime_threads


@dataclass
class GenerateDatasetConfig:
    repo_id: str = "local/lvtg_sim"  # dataset id written to the metadata
    root: str | None = None  # output folder (must not exist); default $HF_LEROBOT_HOME/<repo_id>
    num_episodes: int = 50
    video: bool = True  # RGB cameras as video (tactile frames are always lossless images)
    vcodec: str = "libsvtav1"  # RGB video codec (LeRobot's default; one of LeRobot's VALID_VIDEO_CODECS)
    push_to_hub: bool = False


@dataclass
class SimGenerateConfig:
    env: LVTGSimEnvConfig = field(default_factory=LVTGSimEnvConfig)  # --env.task=..., --env.tactile=...
    dataset: GenerateDatasetConfig = field(default_factory=GenerateDatasetConfig)
    controller: str = "expert"  # "expert" (reads touch) or "blind" (fixed squeeze/depth baseline)
    blind_value: float | None = None  # the blind constant; None = tuned with `tune_blind` first
    seed: int = 0  # episode i uses seed + i
    num_workers: int = 2  # processes, each simulating and writing a shard
    only_successful: bool = False  # drop failed episodes (the expert rarely fails)
    # Noise added to the executed commands, never to the recorded ones (DART-style demos that show how to
    # recover from drift), std in m per action name, e.g. '{"hand_x": 0.003, "gripper": 0.0001}'; {} = none.
    action_noise_std: dict[str, float] = field(default_factory=dict)
    action_noise_correlation: float = 0.8  # AR(1) coefficient of that noise per control step
    # The grasping experts' grip law: "threshold" (stop at a force target) or "servo" (a force
    # controller, also while lifted); None = the expert's default.
    expert_grip_control: str | None = None
    overwrite: bool = False  # replace an existing dataset at the root (once the new one is complete)

    def __post_init__(self):
        if self.controller not in ("expert", "blind"):
            raise ValueError(f"`controller` must be 'expert' or 'blind', got {self.controller!r}")
        if self.dataset.num_episodes < 1:
            raise ValueError(f"`dataset.num_episodes` must be positive, got {self.dataset.num_episodes}")
        if self.num_workers < 1:
            raise ValueError(f"`num_workers` must be >= 1, got {self.num_workers}")
        if self.env.obs_type != "pixels_agent_pos":
            raise ValueError("`env.obs_type` must be 'pixels_agent_pos' to write a dataset with images")
        if self.dataset.video:
            rgb_encoder(self.dataset.vcodec)  # refuses a codec LeRobot does not know or this machine lacks
        self.action_noise()  # refuses unknown action names, negative stds, a correlation outside [0, 1)
        if self.expert_grip_control is not None and self.controller != "expert":
            raise ValueError("`expert_grip_control` applies to `controller=expert` only")
        self.expert_settings()  # refuses a task whose expert has no grip law, or an unknown one

    def expert_settings(self) -> dict:
        """`make_expert` settings from the options ({} = the expert's own)."""
        from lerobot_lvtg.sim.experts import grip_control_settings

        return grip_control_settings(self.env.task, self.expert_grip_control)

    def action_noise(self) -> ActionNoise | None:
        """The executed-command noise, or None without any."""
        noise = ActionNoise(dict(self.action_noise_std), self.action_noise_correlation)
        return noise if noise.scale.any() else None


def rgb_encoder(vcodec: str):
    """LeRobot's encoder config of the RGB cameras for `vcodec`.

    Raises:
        UsageError: LeRobot does not know `vcodec`, or its video backend cannot encode with it here.
    """
    from lerobot.configs.video import RGBEncoderConfig

    try:
        return RGBEncoderConfig(vcodec=vcodec)
    except (ValueError, ImportError) as e:
        raise UsageError(f"`dataset.vcodec`: {e}") from None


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


def save_episode(dataset, frames: dict, task: str) -> None:
    """Add one recorded episode (`run_episode(record=True)`'s frames) to `dataset` and save it."""
    for t in range(len(frames[ACTION])):
        frame = {OBS_STATE: frames["agent_pos"][t], ACTION: frames[ACTION][t], "task": task}
        for cam, images in frames["pixels"].items():
            frame[f"{OBS_IMAGES}.{cam}"] = images[t]
        dataset.add_frame(frame)
    dataset.save_episode()
    demote_realtime_threads()  # the video encoder's real-time threads (`utils/scheduling.py`)


def write_shard(shard: dict, progress=None) -> list[dict]:
    """Simulate and write one shard of episodes into its own `LeRobotDataset` (one per worker process).

    Returns the kept episodes' outcomes; `progress.put(1)` after each simulated episode (for the bar).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_lvtg.sim.env import LVTGSimEnv
    from lerobot_lvtg.sim.rollout import run_episode

    env = LVTGSimEnv(**shard["env_kwargs"])
    dataset = LeRobotDataset.create(
        repo_id=shard["repo_id"], fps=SIM_FPS, features=shard["features"], root=shard["root"],
        robot_type="lvtg_sim", use_videos=shard["video"], image_writer_threads=2,
        rgb_encoder=rgb_encoder(shard["vcodec"]) if shard["video"] else None,
    )  # fmt: skip
    outcomes = []
    try:
        for seed in shard["seeds"]:
            result, frames = run_episode(
                env,
                shard["controller"],
                seed,
                shard["blind_value"],
                record=True,
                action_noise=shard["action_noise"],
                **shard["expert_settings"],
            )
            if progress is not None:
                progress.put(1)
            if shard["only_successful"] and not result.success:
                continue
            save_episode(dataset, frames, shard["task"])
            outcomes.append(asdict(result))
    finally:
        dataset.finalize()
        env.close()
        demote_realtime_threads()
    return outcomes


def _shard_worker(shard: dict, progress, results) -> None:
    """Process entry point: write a shard, report its outcomes (or the error) to the parent."""
    try:
        results.put((shard["index"], write_shard(shard, progress), None))
    except BaseException as e:  # the parent re-raises it with the worker's traceback
        import traceback

        results.put((shard["index"], None, f"{type(e).__name__}: {e}\n{traceback.format_exc()}"))


def _run_shards(shards: list[dict], total: int, desc: str) -> list[list[dict]]:
    """Run the shards in parallel processes with one progress bar; outcomes in shard order."""
    from tqdm import tqdm

    ctx = mp.get_context("spawn")
    progress, results = ctx.Queue(), ctx.Queue()
    procs = [ctx.Process(target=_shard_worker, args=(s, progress, results), daemon=True) for s in shards]
    for proc in procs:
        proc.start()
    done: dict[int, list[dict]] = {}
    try:
        with tqdm(total=total, desc=desc, unit="ep") as bar:
            while len(done) < len(shards):
                while not progress.empty():
                    bar.update(progress.get())
                try:
                    index, outcomes, error = results.get(timeout=0.2)
                except queue.Empty:
                    if any(p.exitcode not in (None, 0) for p in procs):
                        raise RuntimeError("a generator worker process died") from None
                    continue
                if error is not None:
                    raise RuntimeError(f"generator worker {index} failed: {error}")
                done[index] = outcomes
            while not progress.empty():
                bar.update(progress.get())
    finally:
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
            proc.join()
    return [done[i] for i in range(len(shards))]


def check_output_root(root: Path, overwrite: bool) -> None:
    """Refuse an output root that exists, unless `overwrite` and it is a LeRobot dataset; and a read-only one.

    Raises:
        OutputExistsError: `root` exists and `overwrite` is False.
        UsageError: `root` exists but is not a LeRobot dataset (`overwrite` only ever replaces a dataset).
        NotWritableError: `root`, or the folder it would be created in, is read-only.
    """
    if root.exists():
        if not overwrite:
            raise OutputExistsError(
                f"`dataset.root`: {root} already exists (pass --overwrite=true to replace the dataset there)"
            )
        if not is_lerobot_dataset(root):
            raise UsageError(
                f"`dataset.root`: {root} exists and is not a LeRobot dataset (no meta/info.json); "
                "--overwrite=true only replaces a dataset, choose another folder"
            )
    # The new dataset is written beside `root` and swapped in: the parent must be writable.
    require_writable_dir(root.parent, "dataset.root")


def generate(cfg: SimGenerateConfig) -> Path:
    """Generate the dataset; returns its root.

    One worker writes the dataset directly; several workers each write a shard (contiguous seeds, so the
    merged episode order is the seed order) that LeRobot's `aggregate_datasets` then merges.
    """
    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import HF_LEROBOT_HOME

    from lerobot_lvtg.datasets.tactile_calibration import save_dataset_calibrations
    from lerobot_lvtg.sim.fingers import sim_finger_calibration
    from lerobot_lvtg.sim.rollout import tune_blind
    from lerobot_lvtg.sim.tasks import task_class

    root = Path(cfg.dataset.root) if cfg.dataset.root else HF_LEROBOT_HOME / cfg.dataset.repo_id
    # What a killed run left beside the root: its temporary dataset, or the old dataset moved aside.
    recover_interrupted_replace(root)
    remove_stale_temp_dirs(root.parent, f".{root.name}.tmp")
    check_output_root(root, cfg.overwrite)
    blind_value = cfg.blind_value
    if cfg.controller == "blind" and blind_value is None:
        # Tune on seeds disjoint from the dataset's.
        blind_value, _ = tune_blind(cfg.env.task, range(cfg.seed + 10_000_000, cfg.seed + 10_000_030))
        logging.info("blind constant tuned: %s", blind_value)

    env_kwargs = {"task": cfg.env.task, **cfg.env.gym_kwargs}
    env_kwargs.pop("max_episode_steps")
    n = cfg.dataset.num_episodes
    workers = min(cfg.num_workers, n)
    noise = cfg.action_noise()
    # Written into a staging folder beside the target and renamed at the end: a crash leaves no half dataset.
    # The old dataset (with --overwrite) is replaced only once the new one is complete.
    stage = StagedDir(root, replace=True)
    tmp = stage.path
    bounds = np.linspace(0, n, workers + 1).round().astype(int)
    shards = [
        {"index": k, "root": tmp / ("dataset" if workers == 1 else f"shard_{k}"),
         "repo_id": cfg.dataset.repo_id if workers == 1 else f"{cfg.dataset.repo_id}_shard{k}",
         "seeds": [cfg.seed + i for i in range(bounds[k], bounds[k + 1])], "env_kwargs": env_kwargs,
         "features": dataset_features(cfg.env, cfg.dataset.video), "video": cfg.dataset.video,
         "vcodec": cfg.dataset.vcodec,
         "controller": cfg.controller, "blind_value": blind_value, "only_successful": cfg.only_successful,
         "action_noise": noise,
         "expert_settings": cfg.expert_settings(),
         "task": task_class(cfg.env.task).description}
        for k in range(workers)
    ]  # fmt: skip
    with stage:
        if workers == 1:
            from tqdm import tqdm

            with tqdm(total=n, desc=f"lvtg_sim {cfg.env.task}", unit="ep") as bar:
                outcome_lists = [write_shard(shards[0], _BarProgress(bar))]
        else:
            outcome_lists = _run_shards(shards, n, f"lvtg_sim {cfg.env.task} ({workers} processes)")
        outcomes = [o for lst in outcome_lists for o in lst]
        if not outcomes:
            raise RuntimeError("no episode was kept (all failed and --only_successful=true)")
        final = tmp / "dataset"
        if workers > 1:
            kept = [s for s, lst in zip(shards, outcome_lists, strict=True) if lst]
            aggregate_datasets(
                repo_ids=[s["repo_id"] for s in kept], aggr_repo_id=cfg.dataset.repo_id,
                roots=[s["root"] for s in kept], aggr_root=final,
            )  # fmt: skip
        cams = {f: sim_finger_calibration(f.split("_")[1]) for f in ("tactile_left", "tactile_right")}
        save_dataset_calibrations(final, cams, representations=dict.fromkeys(cams, cfg.env.tactile))
        # Each episode says how it was made: which controller, and the noise its commands were executed with.
        made = {"controller": cfg.controller, "action_noise_std": noise.std if noise else {},
                "action_noise_correlation": noise.correlation if noise else None,
                **{f"expert_{k}": v for k, v in cfg.expert_settings().items()}}  # fmt: skip
        lines = "".join(json.dumps({"episode_index": i, **o, **made}) + "\n" for i, o in enumerate(outcomes))
        (final / "meta" / "lvtg_sim_episodes.jsonl").write_text(lines)
        if root.exists():  # another run may have written it meanwhile
            check_output_root(root, cfg.overwrite)
        stage.commit(final)
    rate = np.mean([o["success"] for o in outcomes])
    logging.info("wrote %d episodes to %s (controller %s, success rate %.2f)", len(outcomes), root,
                 cfg.controller, rate)  # fmt: skip
    if cfg.dataset.push_to_hub:
        LeRobotDataset(cfg.dataset.repo_id, root=root).push_to_hub()
    return root


class _BarProgress:
    """`put(n)` adapter from the shard writer to a tqdm bar (single-process case)."""

    def __init__(self, bar):
        self.bar = bar

    def put(self, n: int) -> None:
        self.bar.update(n)


@parser.wrap()
def generate_cli(cfg: SimGenerateConfig) -> None:
    generate(cfg)


@command("lvtg-sim-generate")
def main() -> None:
    """Console entry point `lvtg-sim-generate`; refusals end in one line and exit status 2."""
    init_logging()
    generate_cli()


if __name__ == "__main__":
    main()

"""Roll a trained policy out in the sim with the expert labelling every state it visits (`lvtg-sim-dagger`).

One DAgger round (Ross et al., 2011): the policy drives each episode, the task's scripted expert runs beside
it and computes the command it would give taking over in each state the policy reaches, and the episode is
written as a `LeRobotDataset` episode with those commands as its actions. With `--base_dataset.root`, the
new episodes are appended to a copy of that dataset (LeRobot's `aggregate_datasets`), so the output is the
training set of the next round: train on it (`lvtg-train --dataset.root=...`, from scratch or
fine-tuning with `--policy.path=...`), then run this again with the new policy.

The format is `lvtg-sim-generate`'s (RGB as video, tactile frames as PNG, the fingers' calibration,
`meta/lvtg_sim_episodes.jsonl` with each episode's outcome under the policy and how it was made). Rollout
seeds start at 3,000,000, disjoint from the generator's and `lvtg-sim-eval`'s.

Example:
    ```shell
    lvtg-sim-dagger --policy.path=outputs/raw/checkpoints/last/pretrained_model --env.task=fragile_grasp \\
        --dataset.repo_id=local/sim_fragile_dagger1 --dataset.root=data/sim_fragile_dagger1 \\
        --dataset.num_episodes=40 --base_dataset.root=data/sim_fragile
    ```
"""

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

from lerobot.configs import parser
from lerobot.configs.policies import PreTrainedConfig
from lerobot.utils.utils import init_logging

from lerobot_lvtg.scripts.lvtg_sim_generate import (
    GenerateDatasetConfig,
    check_output_root,
    dataset_features,
    rgb_encoder,
    save_episode,
)
from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig
from lerobot_lvtg.sim.constants import SIM_FPS
from lerobot_lvtg.utils.errors import UsageError, command
from lerobot_lvtg.utils.io import StagedDir
from lerobot_lvtg.utils.paths import (
    is_lerobot_dataset,
    policy_config_from_cli,
    recover_interrupted_replace,
    remove_stale_temp_dirs,
)
from lerobot_lvtg.utils.scheduling import demote_realtime_threads

EPISODES_FILE = "lvtg_sim_episodes.jsonl"


@dataclass
class BaseDatasetConfig:
    # A sim dataset (e.g. `lvtg-sim-generate`'s demos, or the previous round's output) the labelled episodes
    # are appended to; None writes them on their own.
    root: str | None = None


@dataclass
class SimDaggerConfig:
    env: LVTGSimEnvConfig = field(default_factory=LVTGSimEnvConfig)
    # The policy that drives the episodes (`--policy.path=<checkpoint>/pretrained_model`).
    policy: PreTrainedConfig | None = None
    dataset: GenerateDatasetConfig = field(default_factory=GenerateDatasetConfig)
    base_dataset: BaseDatasetConfig = field(default_factory=BaseDatasetConfig)
    seed: int = 3_000_000  # episode i uses seed + i
    # Probability that a step executes the expert's command instead of the policy's (DAgger's beta).
    expert_mix: float = 0.0
    # The labelling expert's grip law (`lvtg-sim-generate --expert_grip_control`); None = its default.
    expert_grip_control: str | None = None
    overwrite: bool = False  # replace an existing dataset at `dataset.root` (once the new one is complete)

    def __post_init__(self):
        self.policy = policy_config_from_cli() or self.policy
        if self.policy is None:
            raise UsageError("`policy.path` is required: the checkpoint whose episodes the expert labels")
        if self.dataset.num_episodes < 1:
            raise UsageError(f"`dataset.num_episodes` must be positive, got {self.dataset.num_episodes}")
        if not 0.0 <= self.expert_mix <= 1.0:
            raise UsageError(f"`expert_mix` must be in [0, 1], got {self.expert_mix}")
        try:
            self.expert_settings()
        except ValueError as e:
            raise UsageError(str(e)) from None
        if self.env.obs_type != "pixels_agent_pos":
            raise UsageError("`env.obs_type` must be 'pixels_agent_pos' to write a dataset with images")
        if self.dataset.video:
            rgb_encoder(self.dataset.vcodec)
        if self.base_dataset.root is not None:
            base = Path(self.base_dataset.root)
            if not is_lerobot_dataset(base):
                raise UsageError(f"`base_dataset.root`: {base} is not a LeRobot dataset (no meta/info.json)")
            if self.dataset.root is not None and Path(self.dataset.root).resolve() == base.resolve():
                raise UsageError("`dataset.root` must differ from `base_dataset.root` (the base is copied)")

    def expert_settings(self) -> dict:
        """`make_expert` settings of the labelling expert ({} = its own)."""
        from lerobot_lvtg.sim.experts import grip_control_settings

        return grip_control_settings(self.env.task, self.expert_grip_control)

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        return ["policy"]


def check_base_features(base_root: Path, features: dict, tactile: str) -> None:
    """Refuse a base dataset whose features or tactile representation differ from the episodes about to be
    appended, naming the key."""
    from lerobot.utils.constants import DEFAULT_FEATURES

    info = json.loads((base_root / "meta" / "info.json").read_text())
    base = {k: v for k, v in info["features"].items() if k not in DEFAULT_FEATURES}
    for key in sorted(set(base) | set(features)):
        if key not in features:
            raise UsageError(
                f"`base_dataset.root`: {base_root} has feature {key!r}, which this env does not make"
            )
        if key not in base:
            raise UsageError(f"`base_dataset.root`: {base_root} lacks feature {key!r} that this env makes")
        want, have = features[key], base[key]
        if have["dtype"] != want["dtype"] or list(have["shape"]) != list(want["shape"]):
            raise UsageError(
                f"`base_dataset.root`: feature {key!r} is {have['dtype']} {list(have['shape'])} there but "
                f"{want['dtype']} {list(want['shape'])} from this env (check --env.tactile and the image sizes)"
            )
    # The tactile frames must also be the same representation (rectified and enhanced frames share a shape).
    index = base_root / "meta" / "lvtg_calibration" / "index.json"
    if index.is_file():
        for camera, entry in json.loads(index.read_text()).get("cameras", {}).items():
            stored = entry.get("representation")
            if stored is not None and stored != tactile:
                raise UsageError(
                    f"`base_dataset.root`: {base_root} stores {camera!r} as {stored!r} frames, this env makes "
                    f"{tactile!r} ones (pass --env.tactile={stored})"
                )


def write_labelled_episodes(cfg: SimDaggerConfig, root: Path, features: dict) -> list[dict]:
    """Run the policy with expert labels and write the episodes to a new dataset at `root`; their outcomes."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    from lerobot_lvtg.sim.env import LVTGSimEnv
    from lerobot_lvtg.sim.policy_rollout import SimPolicy, run_policy_episode
    from lerobot_lvtg.sim.tasks import task_class

    policy = SimPolicy(cfg.policy, cfg.env)
    env_kwargs = dict(cfg.env.gym_kwargs)
    env_kwargs.pop("max_episode_steps")
    env = LVTGSimEnv(task=cfg.env.task, **env_kwargs)
    dataset = LeRobotDataset.create(
        repo_id=cfg.dataset.repo_id, fps=SIM_FPS, features=features, root=root, robot_type="lvtg_sim",
        use_videos=cfg.dataset.video, image_writer_threads=2,
        rgb_encoder=rgb_encoder(cfg.dataset.vcodec) if cfg.dataset.video else None,
    )  # fmt: skip
    task = task_class(cfg.env.task).description
    outcomes = []
    try:
        seeds = range(cfg.seed, cfg.seed + cfg.dataset.num_episodes)
        for seed in tqdm(seeds, desc=f"lvtg_sim {cfg.env.task} (policy, expert labels)", unit="ep"):
            result, frames = run_policy_episode(
                env, policy, seed, expert_labels=True, expert_mix=cfg.expert_mix, **cfg.expert_settings()
            )
            save_episode(dataset, frames, task)
            outcomes.append(asdict(result))
    finally:
        dataset.finalize()
        env.close()
        demote_realtime_threads()
    return outcomes


def dagger(cfg: SimDaggerConfig) -> Path:
    """Write the labelled episodes (appended to the base dataset, if any); returns the dataset's root."""
    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import HF_LEROBOT_HOME

    from lerobot_lvtg.datasets.tactile_calibration import save_dataset_calibrations
    from lerobot_lvtg.sim.fingers import sim_finger_calibration

    root = Path(cfg.dataset.root) if cfg.dataset.root else HF_LEROBOT_HOME / cfg.dataset.repo_id
    recover_interrupted_replace(root)
    remove_stale_temp_dirs(root.parent, f".{root.name}.tmp")
    check_output_root(root, cfg.overwrite)
    features = dataset_features(cfg.env, cfg.dataset.video)
    base = Path(cfg.base_dataset.root) if cfg.base_dataset.root else None
    if base is not None:
        check_base_features(base, features, cfg.env.tactile)
    stage = StagedDir(root, replace=True, create=True)
    with stage:
        labelled = stage.path / ("labelled" if base is not None else "dataset")
        outcomes = write_labelled_episodes(cfg, labelled, features)
        final = stage.path / "dataset"
        lines = []
        if base is not None:
            aggregate_datasets(
                repo_ids=["local/base", cfg.dataset.repo_id], aggr_repo_id=cfg.dataset.repo_id,
                roots=[base, labelled], aggr_root=final,
            )  # fmt: skip
            base_episodes = base / "meta" / EPISODES_FILE
            if base_episodes.is_file():
                lines = base_episodes.read_text().splitlines()
        n_base = json.loads((final / "meta" / "info.json").read_text())["total_episodes"] - len(outcomes)
        cams = {f: sim_finger_calibration(f.split("_")[1]) for f in ("tactile_left", "tactile_right")}
        save_dataset_calibrations(final, cams, representations=dict.fromkeys(cams, cfg.env.tactile))
        made = {"controller": "policy, expert labels", "policy_path": str(cfg.policy.pretrained_path),
                "expert_mix": cfg.expert_mix,
                **{f"expert_{k}": v for k, v in cfg.expert_settings().items()}}  # fmt: skip
        lines += [json.dumps({"episode_index": n_base + i, **o, **made}) for i, o in enumerate(outcomes)]
        (final / "meta" / EPISODES_FILE).write_text("".join(line + "\n" for line in lines))
        if root.exists():  # another run may have written it meanwhile
            check_output_root(root, cfg.overwrite)
        stage.commit(final)
    rate = sum(o["success"] for o in outcomes) / len(outcomes)
    logging.info("wrote %d labelled episodes (%s) to %s; the policy completed %.2f of them",
                 len(outcomes), f"after {n_base} from {base}" if base else "alone", root, rate)  # fmt: skip
    if cfg.dataset.push_to_hub:
        LeRobotDataset(cfg.dataset.repo_id, root=root).push_to_hub()
    return root


@parser.wrap()
def dagger_cli(cfg: SimDaggerConfig) -> None:
    dagger(cfg)


@command("lvtg-sim-dagger")
def main() -> None:
    """Console entry point `lvtg-sim-dagger`; refusals end in one line and exit status 2."""
    init_logging()
    dagger_cli()


if __name__ == "__main__":
    main()

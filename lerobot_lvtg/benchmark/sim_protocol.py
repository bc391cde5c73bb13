"""The paper's protocol on the simulated tasks, as a library.

For every task and seed: generate expert demos (`lvtg-sim-generate`), pretrain the visuo-tactile encoder on
them (`lvtg-pretrain`), train the `act_lvtg` variants with identical data, steps and batch size
(`lerobot-train --policy.tactile_mode=none|raw|pretrained`), evaluate each on the same evaluation seeds
(`lvtg-sim-eval`, disjoint from the demo seeds), and evaluate the scripted expert and the best touch-blind
constant on those seeds too. Every stage is a stock command run as a subprocess, as a user would type it.

Closed-loop success needs a policy that finishes the task, which small budgets do not reach; so each variant
is also scored offline on held-out expert demos (generated with the training ones, never trained on): its
action error per dimension, and the same with the tactile tokens shuffled across the batch. A gripper error
that rises when touch is shuffled is a policy that reads touch.

Used by `benchmarks/bench_sim_protocol.py` (presets "smoke", "small", "cpu", "gpu", "full") and by `lvtg-demo --data=sim`
(a small budget). API:

- `ProtocolBudget`: demos, steps, episodes, seeds, tasks, variants.
- `run_task_seed(task, seed, budget, work, log)` -> {"rows": {controller: metrics}, "timings_s": {...}}.
- `run_protocol(budget, work, log)` -> {task: {seed: run_task_seed(...)}}.
- `summarize(results, tasks, controllers)` -> (summary dict, markdown table), mean and spread over seeds.
- `summarize_offline(results, tasks, variants)` -> (summary dict, markdown table) of the held-out errors.
- `protocol_tables(results, budget)` -> (summary, offline summary, both tables as one markdown text).
"""

import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_lvtg.sim.constants import SIM_TASKS
from lerobot_lvtg.sim.metrics import wilson_interval
from lerobot_lvtg.utils.commands import last_pretrained_model, run_command
from lerobot_lvtg.utils.io import write_json_atomic

TASKS = SIM_TASKS
VARIANTS = ("none", "raw", "pretrained")
# Variants beyond the paper's three (off by default), to measure what makes the pretrained policy read touch:
# the encoder's tactile feature-map cells as extra tokens, or its tactile tower fine-tuned with the policy;
# and the pretrained policy without the frozen visual embedding v, whose RGB frame is then encoded once (by
# ACT's backbone) instead of twice.
EXTRA_VARIANTS = ("pretrained_feature_map", "pretrained_finetune", "pretrained_tactile_only")
VARIANT_ARGS = {
    "none": ["--policy.tactile_mode=none"],
    "raw": ["--policy.tactile_mode=raw"],
    # The frozen encoder's embeddings are cached per frame (exact: the protocol uses no image augmentation).
    "pretrained": ["--policy.tactile_mode=pretrained", "--policy.tactile_cache_features=true"],
    "pretrained_feature_map": [
        "--policy.tactile_mode=pretrained", "--policy.tactile_cache_features=true",
        "--policy.tactile_tokens=feature_map",
    ],
    "pretrained_finetune": ["--policy.tactile_mode=pretrained", "--policy.tactile_encoder_finetune=true"],
    "pretrained_tactile_only": [
        "--policy.tactile_mode=pretrained", "--policy.tactile_cache_features=true",
        "--policy.tactile_use_visual_embedding=false",
    ],
}  # fmt: skip
BASELINES = ("expert", "blind")
CONTROLLER_NAMES = {
    "none": "ACT (vision)",
    "raw": "+ tactile",
    "pretrained": "+ pretraining",
    "pretrained_feature_map": "+ pretraining, feature-map tokens",
    "pretrained_finetune": "+ pretraining, f_t fine-tuned",
    "pretrained_tactile_only": "+ pretraining, no visual embedding",
    "expert": "expert (touch)",
    "blind": "best blind constant",
}
METRICS = ("completion_rate", "duration_s", "slip_count", "damage_count", "efficiency")
# Small ACT (the paper's is dim 512, 4 encoder layers: far beyond 2 CPU cores).
POLICY_ARGS = [
    "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
    "--policy.dim_model=128", "--policy.n_heads=4", "--policy.dim_feedforward=256", "--policy.n_encoder_layers=2",
    "--policy.n_decoder_layers=1", "--policy.n_vae_encoder_layers=1", "--policy.latent_dim=16",
    "--policy.optimizer_lr=1e-4", "--policy.optimizer_lr_backbone=1e-4",
]  # fmt: skip
# First seed of the episodes the policies drive in DAgger rounds: disjoint from the demos' (seed * 100,000
# onwards) and `lvtg-sim-eval`'s (1,000,000 onwards).
DAGGER_SEED = 3_000_000
# Training commands: LeRobot's own, or the same with the dataset decoded once into memory.
TRAINERS = {"lerobot-train": "lerobot.scripts.lerobot_train", "lvtg-train": "lerobot_lvtg.scripts.lvtg_train"}


@dataclass
class ProtocolBudget:
    """How much of the protocol to run.

    Args:
        demos: Expert demonstrations generated per task and seed.
        pretrain_steps: `lvtg-pretrain` optimiser steps.
        train_steps: `lerobot-train` steps of each policy variant.
        eval_episodes: Evaluation episodes of every controller (the same seeds for all).
        seeds: Protocol seeds (demo seeds, training seeds).
        tasks: Sim tasks, from `TASKS`.
        variants: `act_lvtg` tactile modes to train, from `VARIANTS`.
        batch_size: Policy batch size.
        heldout_demos: Extra expert demos per task and seed, never trained on, for the offline action error.
        demo_action_noise: `lvtg-sim-generate --action_noise_std` of the training demos: noise (m, per
            action name) on the commands the expert executes, never on those it records ({} = none). The
            held-out demos are always clean, so the offline error is measured on the expert's own states.
        demo_action_noise_correlation: `lvtg-sim-generate --action_noise_correlation`.
        expert_grip_control: The grasping experts' grip law ("threshold" or "servo", see
            `FragileGraspExpert` and `PourExpert`; None = their default), for the demos, the held-out demos, the DAgger
            labels and the expert's row alike. Tasks whose expert has no grip law ignore it.
        pretrain_batch_size: Encoder batch size (in-batch negatives + 1).
        pretrain_lr: Encoder learning rate (AdamW, linear warm-up over min(100, steps / 10) steps).
        blind_tune_episodes: Episodes per candidate when tuning the blind constant; None = max(10,
            eval_episodes).
        generate_workers: `lvtg-sim-generate` processes.
        reuse: Skip every stage whose output already exists in the work folder (an interrupted run, or
            another variant on the same demos and encoder); the outputs must come from the same budget.
        device: Torch device of the policies' training and evaluation ("cpu", "cuda").
        temporal_ensemble_coeff: ACT's temporal ensembling (a fresh chunk every control step, averaged
            with the earlier chunks' predictions for this step); None executes `n_action_steps` open loop.
        chunk_size: Actions ACT predicts per chunk (the horizon of its L1 loss and of the ensembling).
        n_action_steps: Actions executed per chunk when not ensembling (1 when ensembling).
        relative_action_joints: `act_lvtg`'s relative action dimensions, by name ([] = absolute).
        relative_action_anchor: What they are offsets from: "state" (at the chunk's start) or
            "previous_action" (the command one control step before).
        relative_action_centred: `act_lvtg`'s `relative_action_centred`: offsets standardised about their
            mean (True) or about zero (False: the network's zero output is a hold).
        previous_action_token: `act_lvtg`'s `previous_action_token`: an encoder token for the previous
            command's lead over the state on the relative action dimensions.
        tactile_previous_frame: The `raw` variant's `tactile_previous_frame`: its tactile backbone also sees
            each frame's change since the previous control step (the other variants cannot: ignored there).
        reactive_action_joints: Action dimensions that skip the temporal ensembling and act on the newest
            chunk alone ([] = every dimension ensembled, ACT's way).
        action_loss_weights: Weights of ACT's L1 loss per action dimension, by name ({} = unweighted).
        ema_decay: `act_lvtg`'s `ema_decay`: the policies predict with a moving average of their weights
            (None = the last step's weights, ACT's way).
        ema_warmup_power: `act_lvtg`'s `ema_warmup_power`: how fast that average's window widens.
        inference_int8_encoder: `act_lvtg`'s `inference_int8_encoder` for the variants with a frozen encoder
            (every "pretrained" variant but `pretrained_finetune`): "off", "tactile" or "all".
        trainer: "lvtg-train" (LeRobot's training with the dataset decoded once into memory) or
            "lerobot-train".
        curve_points: Checkpoints per policy on the learning curve (evenly spaced; the last is the final
            policy), each scored offline and closed loop.
        curve_episodes: Closed-loop episodes of each intermediate checkpoint (the final one gets
            `eval_episodes`).
        execution_modes: Other ways to execute the final policies, each scored closed loop on
            `execution_episodes` (the same seeds): ACT's own, without reactive dimensions:
            "ensemble:<coeff>" (temporal ensembling of every dimension) or "steps:<n>" (n actions per
            chunk, open loop).
        execution_episodes: Closed-loop episodes of each execution mode; None = `curve_episodes`.
        execution_variants: The variants whose final policy gets the `execution_modes` sweep.
        dagger_rounds: DAgger rounds (`lvtg-sim-dagger`), 0 = plain behaviour cloning (the paper's). The
            training steps are split into `dagger_rounds + 1` equal parts; after each part but the last,
            the policy drives `dagger_episodes` episodes in which the expert labels every state it
            reaches, they are appended to the variant's training set, and training continues from the
            checkpoint on the grown set (`--policy.path`, LeRobot's fine-tuning).
        dagger_episodes: Episodes the policy drives per DAgger round.
        jobs: Variants trained and evaluated at the same time, each in its own processes with
            `cpu_count // jobs` torch threads. On 2 CPU cores two single-threaded trainings make more steps
            per second together than one two-threaded one (measured in `benchmarks/bench_training.py`).
            A command started while fewer variants are still running gets the idle cores' threads too.
    """

    demos: int = 20
    pretrain_steps: int = 200
    train_steps: int = 300
    eval_episodes: int = 20
    seeds: list[int] = field(default_factory=lambda: [0])
    tasks: list[str] = field(default_factory=lambda: list(TASKS))
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    batch_size: int = 8
    heldout_demos: int = 10
    demo_action_noise: dict[str, float] = field(default_factory=dict)
    demo_action_noise_correlation: float = 0.8
    expert_grip_control: str | None = None
    pretrain_batch_size: int = 32
    pretrain_lr: float = 1e-3
    blind_tune_episodes: int | None = None
    generate_workers: int = 2
    reuse: bool = False
    device: str = "cpu"
    temporal_ensemble_coeff: float | None = 0.01
    chunk_size: int = 20
    n_action_steps: int = 1
    relative_action_joints: list[str] = field(default_factory=lambda: ["gripper"])
    relative_action_anchor: str = "state"
    relative_action_centred: bool = True
    previous_action_token: bool = False
    tactile_previous_frame: bool = False
    reactive_action_joints: list[str] = field(default_factory=lambda: ["gripper"])
    action_loss_weights: dict[str, float] = field(default_factory=lambda: {"gripper": 4.0})
    ema_decay: float | None = None
    ema_warmup_power: float = 0.75
    inference_int8_encoder: str = "off"
    trainer: str = "lvtg-train"
    curve_points: int = 1
    curve_episodes: int = 20
    execution_modes: list[str] = field(default_factory=list)
    execution_episodes: int | None = None
    execution_variants: list[str] = field(default_factory=lambda: ["raw"])
    dagger_rounds: int = 0
    dagger_episodes: int = 40
    jobs: int = 1

    def __post_init__(self):
        for mode in self.execution_modes:
            execution_args(mode)  # raises on a malformed mode
        if self.trainer not in TRAINERS:
            raise ValueError(f"`trainer` must be one of {list(TRAINERS)}; got {self.trainer!r}.")
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError("Temporal ensembling executes one action per chunk: set `n_action_steps=1`.")
        if self.reactive_action_joints and self.temporal_ensemble_coeff is None:
            raise ValueError(
                "`reactive_action_joints` act on a fresh chunk every step, which needs temporal ensembling: "
                "set `temporal_ensemble_coeff` or `reactive_action_joints=[]`."
            )
        # The policy config's own checks of the anchor, the average and the int8 encoder, before anything runs (imported
        # here: this module stays free of torch at import).
        from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig

        ACTLVTGConfig(
            relative_action_joints=self.relative_action_joints,
            relative_action_anchor=self.relative_action_anchor,
            relative_action_centred=self.relative_action_centred,
            previous_action_token=self.previous_action_token,
            ema_decay=self.ema_decay,
            ema_warmup_power=self.ema_warmup_power,
            tactile_mode="pretrained",  # the mode the int8 encoder option applies to
            inference_int8_encoder=self.inference_int8_encoder,
        )
        if self.execution_episodes is not None and self.execution_episodes < 1:
            raise ValueError(f"`execution_episodes` must be >= 1; got {self.execution_episodes}.")
        if self.curve_points < 1 or self.train_steps % self.curve_points:
            raise ValueError(
                f"`curve_points` must be >= 1 and divide `train_steps` ({self.train_steps}); got {self.curve_points}."
            )
        for name, allowed in (("tasks", TASKS), ("variants", (*VARIANTS, *EXTRA_VARIANTS))):
            bad = [v for v in getattr(self, name) if v not in allowed]
            if bad or not getattr(self, name):
                raise ValueError(
                    f"`{name}` must be a non-empty subset of {list(allowed)}; got {getattr(self, name)}."
                )
        names = (
            "demos",
            "pretrain_steps",
            "train_steps",
            "eval_episodes",
            "batch_size",
            "pretrain_batch_size",
            "chunk_size",
            "n_action_steps",
            "curve_episodes",
            "jobs",
        )
        for name in names:
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1; got {getattr(self, name)}.")
        if not self.seeds:
            raise ValueError("`seeds` must not be empty.")
        if self.dagger_rounds < 0 or self.dagger_episodes < 1:
            raise ValueError(
                f"`dagger_rounds` must be >= 0 and `dagger_episodes` >= 1; got {self.dagger_rounds} and "
                f"{self.dagger_episodes}."
            )
        if self.train_steps % (self.dagger_rounds + 1):
            raise ValueError(
                f"`train_steps` ({self.train_steps}) must split into `dagger_rounds + 1` "
                f"({self.dagger_rounds + 1}) equal parts."
            )
        if self.heldout_demos < 1:
            raise ValueError(f"`heldout_demos` must be >= 1; got {self.heldout_demos}.")
        for task in self.tasks:
            self.expert_args(task)  # refuses an unknown grip law

    def expert_args(self, task: str) -> list[str]:
        """The expert options of `task`'s demo, DAgger and expert-row commands."""
        from lerobot_lvtg.sim.experts import GRIP_CONTROL_TASKS, grip_control_settings

        if self.expert_grip_control is None or task not in GRIP_CONTROL_TASKS:
            return []
        grip_control_settings(task, self.expert_grip_control)
        return [f"--expert_grip_control={self.expert_grip_control}"]

    @property
    def round_steps(self) -> int:
        """Training steps before each DAgger round and after the last (all of them without DAgger)."""
        return self.train_steps // (self.dagger_rounds + 1)

    @property
    def controllers(self) -> tuple[str, ...]:
        return (*self.variants, *BASELINES)

    def policy_args(self) -> list[str]:
        """The `act_lvtg` arguments shared by every variant: model size, execution, action targets."""
        ensemble = self.temporal_ensemble_coeff
        return [
            *POLICY_ARGS,
            f"--policy.chunk_size={self.chunk_size}",
            f"--policy.temporal_ensemble_coeff={'null' if ensemble is None else ensemble}",
            f"--policy.n_action_steps={self.n_action_steps}",
            # JSON lists: draccus reads a bare [gripper] only without a config file (not after --policy.path).
            f"--policy.relative_action_joints={json.dumps(self.relative_action_joints)}",
            f"--policy.relative_action_anchor={self.relative_action_anchor}",
            f"--policy.relative_action_centred={str(self.relative_action_centred).lower()}",
            f"--policy.previous_action_token={str(self.previous_action_token).lower()}",
            f"--policy.reactive_action_joints={json.dumps(self.reactive_action_joints)}",
            f"--policy.action_loss_weights={json.dumps(self.action_loss_weights)}",
            f"--policy.ema_decay={'null' if self.ema_decay is None else self.ema_decay}",
            f"--policy.ema_warmup_power={self.ema_warmup_power}",
        ]

    def variant_args(self, variant: str) -> list[str]:
        """The `act_lvtg` arguments of one variant: its tactile mode, and the options only it supports."""
        args = list(VARIANT_ARGS[variant])
        if self.tactile_previous_frame and variant == "raw":
            args.append("--policy.tactile_previous_frame=true")
        if (
            self.inference_int8_encoder != "off"
            and variant.startswith("pretrained")
            and "finetune" not in variant
        ):
            args.append(f"--policy.inference_int8_encoder={self.inference_int8_encoder}")
        return args


def execution_args(mode: str) -> list[str]:
    """`lvtg-sim-eval` overrides of a checkpoint's execution, ACT's own (no reactive dimensions):
    "ensemble:<coeff>" or "steps:<n>"."""
    kind, _, value = mode.partition(":")
    act_only = "--policy.reactive_action_joints=[]"
    try:
        if kind == "ensemble":
            return [f"--policy.temporal_ensemble_coeff={float(value)}", "--policy.n_action_steps=1", act_only]
        if kind == "steps" and int(value) >= 1:
            return [
                "--policy.temporal_ensemble_coeff=null",
                f"--policy.n_action_steps={int(value)}",
                act_only,
            ]
    except ValueError:
        pass
    raise ValueError(f"execution mode must be 'ensemble:<coeff>' or 'steps:<n>' (n >= 1); got {mode!r}.")


class CoreShare:
    """Torch threads for the commands of variants run `jobs` at a time: the cores split among the variants
    that are not finished, at most `jobs` of them. The last variant running gets every core; None (the
    library's default) when variants run one at a time."""

    def __init__(self, cores: int, jobs: int, variants: int):
        self.cores, self.jobs, self.unfinished = cores, jobs, variants
        self._lock = threading.Lock()

    def threads(self) -> int | None:
        if self.jobs == 1:
            return None
        with self._lock:
            return max(1, self.cores // max(1, min(self.jobs, self.unfinished)))

    def finished(self) -> None:
        with self._lock:
            self.unfinished -= 1


def _py(module: str) -> list[str]:
    return [sys.executable, "-m", module]


def _read_metrics(path: Path) -> dict:
    """An `lvtg-sim-eval` metrics file without its per-episode results; null (e.g. the duration when no
    episode succeeded: JSON has no NaN) is read back as NaN, which the summaries skip."""
    metrics = json.loads(path.read_text())
    metrics.pop("per_episode", None)
    return {k: (math.nan if v is None else v) for k, v in metrics.items()}


def run_task_seed(
    task: str,
    seed: int,
    budget: ProtocolBudget,
    work: Path,
    log: Path,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Demos -> encoder -> policies -> evaluation (+ expert and blind), for one task and seed.

    Args:
        task: Sim task name.
        seed: Protocol seed: demos use seeds from `seed * 100_000`, trainings use `seed`.
        budget: The budget.
        work: Folder for the datasets, checkpoints and metric files (`<work>/<task>_s<seed>/`).
        log: File every command's output is appended to.
        progress: Called with a line before each stage.

    Returns:
        {"rows": {controller: lvtg-sim-eval metrics without per-episode results}, "offline": {variant:
        `evaluate_policy_offline` on the held-out demos}, "curves": {variant: [{"step", "closed_loop",
        "offline"} per checkpoint]}, "execution": {variant: {mode: metrics}} of the execution sweep,
        "timings_s": {stage: s}}.
    """
    import torch
    from lerobot.common.train_utils import get_step_checkpoint_dir
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR

    from lerobot_lvtg.policies.act_lvtg.evaluation import evaluate_policy_offline

    say = progress or (lambda _msg: None)

    def reused(path: Path) -> Path | None:
        return path if budget.reuse else None

    root = work / f"{task}_s{seed}"
    ds, heldout_ds = root / "demos", root / "heldout_demos"
    repo, heldout_repo = f"local/sim_{task}_s{seed}", f"local/sim_{task}_s{seed}_heldout"
    timings = {}
    noisy = " with executed-command noise" if budget.demo_action_noise else ""
    say(f"[{task} seed {seed}] lvtg-sim-generate: {budget.demos} expert demos{noisy}")
    timings["generate"] = run_command(_py("lerobot_lvtg.scripts.lvtg_sim_generate") + [
        f"--env.task={task}", f"--dataset.repo_id={repo}", f"--dataset.root={ds}",
        f"--dataset.num_episodes={budget.demos}", f"--seed={seed * 100_000}",
        f"--num_workers={budget.generate_workers}",
        f"--action_noise_std={json.dumps(budget.demo_action_noise)}",
        f"--action_noise_correlation={budget.demo_action_noise_correlation}", *budget.expert_args(task),
    ], log, reuse=reused(ds / "meta" / "info.json"))  # fmt: skip
    # The held-out demos continue the training demos' seeds, and are clean: the expert's own states.
    say(f"[{task} seed {seed}] lvtg-sim-generate: {budget.heldout_demos} held-out expert demos")
    timings["generate_heldout"] = run_command(_py("lerobot_lvtg.scripts.lvtg_sim_generate") + [
        f"--env.task={task}", f"--dataset.repo_id={heldout_repo}", f"--dataset.root={heldout_ds}",
        f"--dataset.num_episodes={budget.heldout_demos}", f"--seed={seed * 100_000 + budget.demos}",
        f"--num_workers={budget.generate_workers}", *budget.expert_args(task),
    ], log, reuse=reused(heldout_ds / "meta" / "info.json"))  # fmt: skip
    heldout = list(range(budget.heldout_demos))
    encoder = None
    if any(v.startswith("pretrained") for v in budget.variants):
        enc_dir = root / "encoder"
        say(f"[{task} seed {seed}] lvtg-pretrain: {budget.pretrain_steps} encoder steps")
        timings["pretrain"] = run_command(_py("lerobot_lvtg.scripts.lvtg_pretrain") + [
            f"--dataset.repo_id={repo}", f"--dataset.root={ds}", f"--output_dir={enc_dir}",
            f"--steps={budget.pretrain_steps}", f"--batch_size={budget.pretrain_batch_size}", "--num_workers=0",
            f"--save_freq={budget.pretrain_steps}", "--encoder.state_dim=4", "--encoder.embed_dim=64",
            f"--optimizer.lr={budget.pretrain_lr}", "--scheduler.type=constant_with_warmup",
            f"--scheduler.num_warmup_steps={min(100, max(1, budget.pretrain_steps // 10))}",
            # f_v is frozen: computing its features once per frame is exact without RGB augmentation.
            "--cache_visual_features=true", "--augmentation.visual=false",
            "--wandb.enable=false", "--progress_bar=false", f"--seed={seed}",
        ], log, reuse=reused(last_pretrained_model(enc_dir)))  # fmt: skip
        encoder = last_pretrained_model(enc_dir)
    every = budget.train_steps // budget.curve_points
    cores = CoreShare(os.cpu_count() or 1, budget.jobs, len(budget.variants))
    threads = cores.threads
    offline_lock = threading.Lock()

    def run_variant(variant: str) -> tuple[list, dict, dict]:
        try:
            return _train_and_score(variant)
        finally:
            cores.finished()

    def _train_and_score(variant: str) -> tuple[list, dict, dict]:
        """Train one variant, then score its checkpoints: (curve, execution sweep, timings)."""
        extra = [f"--policy.tactile_encoder_path={encoder}"] if variant.startswith("pretrained") else []
        stage_times, curve, sweep = {}, [], {}
        # One training per DAgger round (a single one without): each continues from the previous one's
        # last checkpoint, on the previous training set plus the episodes that checkpoint drove.
        round_steps = budget.round_steps
        save_every = math.gcd(every, round_steps)
        outs = [
            root / (f"policy_{variant}" + (f"_dagger{k}" if k else ""))
            for k in range(budget.dagger_rounds + 1)
        ]
        train_repo, train_set = repo, ds
        for k, out in enumerate(outs):
            if not k:
                init = [
                    "--policy.type=act_lvtg",
                    *budget.variant_args(variant),
                    *budget.policy_args(),
                    *extra,
                ]
            else:
                previous = (
                    get_step_checkpoint_dir(outs[k - 1], round_steps, round_steps) / PRETRAINED_MODEL_DIR
                )
                train_repo, grown = f"{repo}_{variant}_dagger{k}", root / f"dagger{k}_{variant}"
                say(
                    f"[{task} seed {seed}] lvtg-sim-dagger {variant} round {k}: {budget.dagger_episodes} episodes"
                )
                stage_times[f"dagger_{variant}_{k}"] = run_command(_py("lerobot_lvtg.scripts.lvtg_sim_dagger") + [
                    f"--policy.path={previous}", f"--policy.device={budget.device}", f"--env.task={task}",
                    f"--dataset.repo_id={train_repo}", f"--dataset.root={grown}",
                    f"--dataset.num_episodes={budget.dagger_episodes}", f"--base_dataset.root={train_set}",
                    f"--seed={DAGGER_SEED + seed * 100_000 + (k - 1) * budget.dagger_episodes}",
                    *budget.expert_args(task),
                ], log, reuse=reused(grown / "meta" / "info.json"), threads=threads())  # fmt: skip
                train_set, init = grown, [f"--policy.path={previous}"]
            steps = f"{round_steps} steps" + (f" (DAgger round {k})" if k else "")
            say(f"[{task} seed {seed}] {budget.trainer} act_lvtg {variant}: {steps}")
            stage_times[f"train_{variant}" + (f"_dagger{k}" if k else "")] = run_command(
                _py(TRAINERS[budget.trainer]) + [
                    *init, f"--policy.device={budget.device}",
                    f"--dataset.repo_id={train_repo}", f"--dataset.root={train_set}", "--num_workers=0",
                    f"--batch_size={budget.batch_size}", f"--steps={round_steps}",
                    f"--save_freq={save_every}", f"--log_freq={max(1, round_steps // 10)}",
                    "--wandb.enable=false", f"--seed={seed}", f"--output_dir={out}",
                ], log, reuse=reused(get_step_checkpoint_dir(out, round_steps, round_steps)), threads=threads(),
            )  # fmt: skip

        def checkpoint_at(step: int) -> Path:
            k = (step - 1) // round_steps
            return (
                get_step_checkpoint_dir(outs[k], round_steps, step - k * round_steps) / PRETRAINED_MODEL_DIR
            )

        for step in range(every, budget.train_steps + 1, every):
            final = step == budget.train_steps
            checkpoint = checkpoint_at(step)
            episodes = budget.eval_episodes if final else budget.curve_episodes
            say(
                f"[{task} seed {seed}] {variant} step {step}: offline on {budget.heldout_demos} held-out demos"
            )
            t0 = time.perf_counter()
            offline_file = root / f"offline_{variant}_{step}.json"
            if budget.reuse and offline_file.exists():
                offline_step = json.loads(offline_file.read_text())
            else:
                # In this process, so one variant at a time: concurrent video decoding in one process
                # crashes FFmpeg's libavutil (measured: a segfault with --jobs=2).
                with offline_lock:
                    if (n_threads := threads()) is not None:  # process-wide: safe under the lock, the
                        torch.set_num_threads(n_threads)  # only in-process torch work
                    offline_step = evaluate_policy_offline(checkpoint, heldout_repo, heldout_ds, heldout)
                write_json_atomic(offline_file, offline_step, default=float)
            stage_times[f"offline_{variant}_{step}"] = time.perf_counter() - t0
            metrics_file = root / f"eval_{variant}_{step}.json"
            say(f"[{task} seed {seed}] {variant} step {step}: lvtg-sim-eval, {episodes} episodes")
            stage_times[f"eval_{variant}_{step}"] = run_command(_py("lerobot_lvtg.scripts.lvtg_sim_eval") + [
                f"--policy.path={checkpoint}", f"--policy.device={budget.device}",
                f"--env.task={task}", f"--n_episodes={episodes}", f"--output_path={metrics_file}",
            ], log, reuse=reused(metrics_file), threads=threads())  # fmt: skip
            curve.append({"step": step, "closed_loop": _read_metrics(metrics_file), "offline": offline_step})
        if variant in budget.execution_variants:
            n_sweep = budget.execution_episodes or budget.curve_episodes
            for mode in budget.execution_modes:
                metrics_file = root / f"eval_{variant}_{mode.replace(':', '_')}.json"
                say(f"[{task} seed {seed}] {variant} executed {mode}: lvtg-sim-eval, {n_sweep} episodes")
                stage_times[f"eval_{variant}_{mode}"] = run_command(_py("lerobot_lvtg.scripts.lvtg_sim_eval") + [
                    f"--policy.path={checkpoint}", f"--policy.device={budget.device}", *execution_args(mode),
                    f"--env.task={task}", f"--n_episodes={n_sweep}", f"--output_path={metrics_file}",
                ], log, reuse=reused(metrics_file), threads=threads())  # fmt: skip
                sweep[mode] = _read_metrics(metrics_file)
        return curve, sweep, stage_times

    rows, offline, curves, execution = {}, {}, {}, {}

    def record(variant: str, result: tuple[list, dict, dict]) -> None:
        curves[variant], sweep, stage_times = result
        rows[variant] = curves[variant][-1]["closed_loop"]
        offline[variant] = curves[variant][-1]["offline"]
        if sweep:
            execution[variant] = sweep
        timings.update(stage_times)
        # What is measured so far survives a later failure or an interrupted run.
        partial = {
            "rows": rows,
            "offline": offline,
            "curves": curves,
            "execution": execution,
            "timings_s": timings,
        }
        write_json_atomic(root / "partial_results.json", partial, default=float)

    if budget.jobs == 1:
        for variant in budget.variants:
            record(variant, run_variant(variant))
    else:
        # The in-process offline scoring of concurrent variants sets this process's torch threads.
        torch_threads = torch.get_num_threads()
        try:
            with ThreadPoolExecutor(max_workers=budget.jobs) as pool:
                futures = {v: pool.submit(run_variant, v) for v in budget.variants}
                for variant in budget.variants:  # recorded in the budget's order
                    record(variant, futures[variant].result())
        finally:
            torch.set_num_threads(torch_threads)
    tune = budget.blind_tune_episodes or max(10, budget.eval_episodes)
    for controller in BASELINES:
        metrics_file = root / f"eval_{controller}.json"
        say(f"[{task} seed {seed}] lvtg-sim-eval {controller}: {budget.eval_episodes} episodes")
        timings[f"eval_{controller}"] = run_command(_py("lerobot_lvtg.scripts.lvtg_sim_eval") + [
            f"--controller={controller}", f"--env.task={task}", f"--n_episodes={budget.eval_episodes}",
            f"--blind_tune_episodes={tune}", f"--output_path={metrics_file}",
            *(budget.expert_args(task) if controller == "expert" else []),
        ], log, reuse=reused(metrics_file))  # fmt: skip
        rows[controller] = _read_metrics(metrics_file)
    return {"rows": rows, "offline": offline, "curves": curves, "execution": execution, "timings_s": timings}


def run_protocol(
    budget: ProtocolBudget, work: Path, log: Path, progress: Callable[[str], None] | None = None
) -> dict:
    """`run_task_seed` for every task and seed of the budget: {task: {seed: result}}."""
    work.mkdir(parents=True, exist_ok=True)
    return {
        t: {s: run_task_seed(t, s, budget, work, log, progress) for s in budget.seeds} for t in budget.tasks
    }


def aggregate(values: list[float]) -> dict:
    """Mean, spread (population std) and count over seeds, ignoring NaN (no successful episode)."""
    finite = [v for v in values if not (isinstance(v, float) and math.isnan(v))]
    if not finite:
        return {"mean": math.nan, "std": math.nan, "n": 0}
    return {"mean": float(np.mean(finite)), "std": float(np.std(finite)), "n": len(finite)}


def _nanmean(values: list[float]) -> float:
    finite = [float(v) for v in values if not math.isnan(float(v))]
    return float(np.mean(finite)) if finite else math.nan


def completion_cell(pooled: dict) -> str:
    """`rate [lo, hi]` of a `pooled_completion` result, as every table shows it."""
    return "{:.2f} [{:.2f}, {:.2f}]".format(pooled["rate"], *pooled["ci95"])


def pooled_completion(rows: list[dict]) -> dict:
    """Completion over every episode of `rows` (lvtg-sim-eval metrics), with its Wilson 95 % interval."""

    n = sum(int(r["episodes"]) for r in rows)
    successes = sum(round(float(r["completion_rate"]) * int(r["episodes"])) for r in rows)
    lo, hi = wilson_interval(successes, n)
    return {"successes": successes, "episodes": n, "rate": successes / n if n else math.nan, "ci95": [lo, hi]}


def summarize(
    results: dict, tasks: list[str], controllers: tuple[str, ...] = (*VARIANTS, *BASELINES)
) -> tuple[dict, str]:
    """Per task and the average over tasks: {task: {controller: {metric: aggregate}}} and a markdown table.

    The average row averages the tasks within each seed first, then aggregates over seeds. Completion
    also gets the Wilson 95 % interval of all its episodes pooled (over seeds, and tasks for the average).
    """
    summary = {}
    lines = ["| task | controller | completion [95 % CI] | duration (s) | slips | damage | efficiency |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for task in [*tasks, "average"]:
        summary[task] = {}
        for c in controllers:
            task_list = tasks if task == "average" else [task]
            all_rows = [results[t][s]["rows"][c] for t in task_list for s in results[t]]
            if task == "average":
                per_seed = [
                    {m: _nanmean([results[t][s]["rows"][c][m] for t in tasks]) for m in METRICS}
                    for s in results[tasks[0]]
                ]
            else:
                per_seed = [results[task][s]["rows"][c] for s in results[task]]
            summary[task][c] = {m: aggregate([float(r[m]) for r in per_seed]) for m in METRICS}
            pooled = pooled_completion(all_rows)
            summary[task][c]["completion_pooled"] = pooled
            cells = []
            for m in METRICS:
                a = summary[task][c][m]
                cell = (
                    "-"
                    if a["n"] == 0
                    else (f"{a['mean']:.2f} ± {a['std']:.2f}" if a["n"] > 1 else f"{a['mean']:.2f}")
                )
                if m == "completion_rate":
                    cell += " [{:.2f}, {:.2f}]".format(*pooled["ci95"])
                cells.append(cell)
            lines.append(f"| {task} | {CONTROLLER_NAMES[c]} | " + " | ".join(cells) + " |")
    return summary, "\n".join(lines)


def summarize_offline(results: dict, tasks: list[str], variants: list[str]) -> tuple[dict, str]:
    """Held-out action errors per task and variant, mean and spread over seeds, and a markdown table.

    Columns: mean absolute error of the arm targets (x, y, z: m) and of the gripper target (m), and the
    gripper error with the tactile tokens shuffled across the batch (vision-only has no touch to shuffle).
    """
    summary = {}
    lines = [
        "| task | controller | arm MAE | gripper MAE | gripper MAE, touch shuffled |",
        "|---|---|---|---|---|",
    ]
    for task in tasks:
        summary[task] = {}
        for v in variants:
            per_seed = [results[task][s]["offline"][v] for s in results[task]]
            cols = {
                "arm_mae": [float(np.mean(r["action_mae_per_dim"][:-1])) for r in per_seed],
                "gripper_mae": [r["action_mae_per_dim"][-1] for r in per_seed],
                "gripper_mae_touch_shuffled": [
                    math.nan if r["action_mae_per_dim_touch_shuffled"] is None
                    else r["action_mae_per_dim_touch_shuffled"][-1]
                    for r in per_seed
                ],
            }  # fmt: skip
            summary[task][v] = {k: aggregate(vals) for k, vals in cols.items()}
            cells = []
            for k in cols:
                a = summary[task][v][k]
                if a["n"] == 0:
                    cells.append("-")
                else:
                    cells.append(f"{a['mean']:.5f} ± {a['std']:.5f}" if a["n"] > 1 else f"{a['mean']:.5f}")
            lines.append(f"| {task} | {CONTROLLER_NAMES[v]} | " + " | ".join(cells) + " |")
    return summary, "\n".join(lines)


def protocol_tables(results: dict, budget: ProtocolBudget) -> tuple[dict, dict, str]:
    """`summarize` and `summarize_offline` of a `run_protocol` result, and both tables as one markdown text."""
    summary, table = summarize(results, budget.tasks, budget.controllers)
    offline_summary, offline_table = summarize_offline(results, budget.tasks, budget.variants)
    text = (
        f"{table}\n\nOffline action error on {budget.heldout_demos} held-out expert demos per task "
        f"(mean |a - a_hat| over the predicted chunk, metres):\n\n{offline_table}"
    )
    return summary, offline_summary, text


def learning_curve_table(results: dict, budget: ProtocolBudget) -> str:
    """Markdown: per task, seed, variant and checkpoint, closed-loop completion and held-out gripper error."""
    lines = [
        "| task | seed | controller | step | completion [95 % CI] | episodes | gripper MAE (mm) | "
        "gripper MAE, touch shuffled (mm) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task in budget.tasks:
        for seed, result in results[task].items():
            for variant, points in result.get("curves", {}).items():
                for p in points:
                    pooled = pooled_completion([p["closed_loop"]])
                    mae = p["offline"]["action_mae_per_dim"][-1] * 1000
                    shuffled = p["offline"]["action_mae_per_dim_touch_shuffled"]
                    cell = "-" if shuffled is None else f"{shuffled[-1] * 1000:.3f}"
                    lines.append(
                        f"| {task} | {seed} | {CONTROLLER_NAMES[variant]} | {p['step']} | "
                        f"{completion_cell(pooled)} | {pooled['episodes']} | {mae:.3f} | {cell} |"
                    )
    return "\n".join(lines)


def execution_table(results: dict, budget: ProtocolBudget) -> str:
    """Markdown: closed-loop completion of the final policies under each execution mode."""
    lines = ["| task | seed | controller | execution | completion [95 % CI] | episodes | damage | slips |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for task in budget.tasks:
        for seed, result in results[task].items():
            for variant, modes in result.get("execution", {}).items():
                for mode, m in modes.items():
                    pooled = pooled_completion([m])
                    lines.append(
                        f"| {task} | {seed} | {CONTROLLER_NAMES[variant]} | {mode} | {completion_cell(pooled)} | "
                        f"{pooled['episodes']} | {m['damage_count']} | {m['slip_count']} |"
                    )
    return "\n".join(lines)


def plot_learning_curves(results: dict, budget: ProtocolBudget) -> bytes:
    """PNG bytes: per task, closed-loop completion (Wilson 95 % bars) and held-out gripper error against
    training steps, one line per variant (first seed), with the expert and blind levels."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(budget.tasks), figsize=(5 * len(budget.tasks), 7), squeeze=False)
    for col, task in enumerate(budget.tasks):
        seed, result = next(iter(results[task].items()))
        ax_cl, ax_off = axes[0, col], axes[1, col]
        for variant, points in result.get("curves", {}).items():
            steps = [p["step"] for p in points]
            pooled = [pooled_completion([p["closed_loop"]]) for p in points]
            rate = np.array([p["rate"] for p in pooled])
            # Clipped: a rate and its interval are computed apart, and may differ by rounding at 0 or 1.
            lo = np.maximum(0.0, rate - np.array([p["ci95"][0] for p in pooled]))
            hi = np.maximum(0.0, np.array([p["ci95"][1] for p in pooled]) - rate)
            ax_cl.errorbar(steps, rate, yerr=[lo, hi], marker="o", capsize=3, label=CONTROLLER_NAMES[variant])
            mae = [p["offline"]["action_mae_per_dim"][-1] * 1000 for p in points]
            ax_off.plot(steps, mae, marker="o", label=CONTROLLER_NAMES[variant])
        for baseline, style in (("expert", "--"), ("blind", ":")):
            if baseline in result["rows"]:
                ax_cl.axhline(result["rows"][baseline]["completion_rate"], color="grey", linestyle=style,
                              label=CONTROLLER_NAMES[baseline])  # fmt: skip
        ax_cl.set_title(f"{task} (seed {seed}): closed-loop completion")
        ax_cl.set_ylim(-0.02, 1.02)
        ax_off.set_title(f"{task}: held-out gripper error")
        ax_off.set_ylabel("MAE (mm)")
        for ax in (ax_cl, ax_off):
            ax.set_xlabel("training step")
            ax.grid(alpha=0.3)
        ax_cl.legend(fontsize=8)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    return buffer.getvalue()

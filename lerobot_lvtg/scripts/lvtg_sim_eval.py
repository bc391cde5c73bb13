"""Evaluate a policy, the scripted expert or the touch-blind baseline on a sim task (`lvtg-sim-eval`).

Prints the paper's metrics over `n_episodes` (>= 50 by default: 10 trials cannot separate 0.42 from 0.54):
completion rate, task duration (seconds, successful episodes), slip and damage counts, and the efficiency
score = completion rate / duration. Evaluation seeds start at `seed` (default 1,000,000, disjoint from the
generator's 0..N); the blind baseline's constant is tuned first on other seeds.

Examples:
    ```shell
    lvtg-sim-eval --env.task=wipe --controller=expert
    lvtg-sim-eval --env.task=wipe --controller=blind
    lvtg-sim-eval --env.task=pour --controller=expert --touch_refresh_steps=10   # how reactive must it be?
    lvtg-sim-eval --env.task=fragile_grasp --expert_position_error=0.004 --expert_centre_by_touch=false
    lvtg-sim-eval --env.task=fragile_grasp --n_episodes=5 --trace_path=trace.jsonl   # every step's forces
    lvtg-sim-eval --env.task=fragile_grasp --policy.path=outputs/train/act/checkpoints/last/pretrained_model \\
        --policy.device=cpu --output_path=eval_fragile.json
    ```
"""

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from lerobot.configs import parser
from lerobot.configs.policies import PreTrainedConfig
from lerobot.utils.utils import init_logging

from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig
from lerobot_lvtg.sim.metrics import episode_metrics, format_metrics
from lerobot_lvtg.utils.errors import command
from lerobot_lvtg.utils.io import write_json_atomic
from lerobot_lvtg.utils.paths import policy_config_from_cli

CONTROLLERS = ("policy", "expert", "blind")


@dataclass
class SimEvalConfig:
    env: LVTGSimEnvConfig = field(default_factory=LVTGSimEnvConfig)
    # A trained policy (`--policy.path=<checkpoint>/pretrained_model`); selects controller "policy".
    policy: PreTrainedConfig | None = None
    controller: str = "expert"  # "policy", "expert" or "blind"
    n_episodes: int = 50
    seed: int = 1_000_000  # first evaluation seed
    blind_value: float | None = None  # the blind constant; None = tuned on `blind_tune_episodes` seeds
    blind_tune_episodes: int = 30
    output_path: str | None = None  # write the metrics (and per-episode results) as JSON here
    # Write every control step (action, state, pad normal and shear forces, events) as JSON Lines here.
    trace_path: str | None = None
    # Diagnostic of the expert: its touch readings refreshed only every N control steps (what a policy
    # running open-loop chunks of N actions sees); 1 = the plain expert.
    touch_refresh_steps: int = 1
    # Diagnostics of the grasping experts: the error (m) of their estimate of the object's y (None: their
    # own, 3 mm), and whether they re-centre by touch (None: they do). How precise must vision be?
    expert_position_error: float | None = None
    expert_centre_by_touch: bool | None = None
    # The grasping experts' grip law: "threshold" or "servo" (see `FragileGraspExpert`, `PourExpert`);
    # None: its default.
    expert_grip_control: str | None = None

    def __post_init__(self):
        from_cli = policy_config_from_cli()
        if from_cli is not None:
            self.policy, self.controller = from_cli, "policy"
        if self.controller not in CONTROLLERS:
            raise ValueError(f"`controller` must be one of {list(CONTROLLERS)}, got {self.controller!r}")
        if self.controller == "policy" and self.policy is None:
            raise ValueError("`controller=policy` needs `--policy.path=<checkpoint>/pretrained_model`")
        if self.n_episodes < 1:
            raise ValueError(f"`n_episodes` must be positive, got {self.n_episodes}")
        if self.touch_refresh_steps < 1:
            raise ValueError(f"`touch_refresh_steps` must be >= 1, got {self.touch_refresh_steps}")
        for name in ("touch_refresh_steps", "expert_position_error", "expert_centre_by_touch",
                     "expert_grip_control"):  # fmt: skip
            unset = getattr(self, name) == 1 if name == "touch_refresh_steps" else getattr(self, name) is None
            if not unset and self.controller != "expert":
                raise ValueError(
                    f"`{name}` applies to `controller=expert` only, got controller={self.controller!r}"
                )
        if self.expert_position_error is not None or self.expert_centre_by_touch is not None:
            from lerobot_lvtg.sim.experts import GRASP_EXPERT_TASKS

            if self.env.task not in GRASP_EXPERT_TASKS:
                raise ValueError(
                    "`expert_position_error` and `expert_centre_by_touch` apply to the grasping tasks "
                    f"{list(GRASP_EXPERT_TASKS)}; got env.task={self.env.task!r}"
                )
        from lerobot_lvtg.sim.experts import grip_control_settings

        grip_control_settings(self.env.task, self.expert_grip_control)
        if self.expert_position_error is not None and self.expert_position_error < 0:
            raise ValueError(f"`expert_position_error` must be >= 0 m, got {self.expert_position_error}")

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        return ["policy"]


def evaluate_policy(
    cfg: SimEvalConfig, seeds, trace: list[dict] | None = None, latencies: list[float] | None = None
) -> list:
    """Roll a trained LeRobot policy out in the env, the way `lerobot-eval` does, keeping the sim's events;
    with `trace` (a list), every step's `lerobot_lvtg.sim.trace.step_record` is appended to it, and with
    `latencies` (a list), every step's `select_action` wall time (s)."""
    from lerobot_lvtg.sim.env import LVTGSimEnv
    from lerobot_lvtg.sim.policy_rollout import SimPolicy, run_policy_episode

    policy = SimPolicy(cfg.policy, cfg.env)
    kwargs = dict(cfg.env.gym_kwargs)
    kwargs.pop("max_episode_steps")
    env = LVTGSimEnv(task=cfg.env.task, **kwargs)
    try:
        return [run_policy_episode(env, policy, int(seed), trace)[0] for seed in seeds]
    finally:
        env.close()
        if latencies is not None:
            latencies.extend(policy.select_action_seconds)


def latency_summary(seconds: list[float]) -> dict:
    """Median, 90th percentile and maximum (ms) of `select_action` wall times, the call count and the
    torch threads they ran on (what the 40 ms control period of 25 fps is set against)."""
    import torch

    ms = np.asarray(seconds, dtype=float) * 1e3
    return {
        "median": float(np.median(ms)),
        "p90": float(np.quantile(ms, 0.9)),
        "max": float(ms.max()),
        "calls": int(ms.size),
        "torch_threads": torch.get_num_threads(),
    }


def run(cfg: SimEvalConfig) -> dict:
    from lerobot_lvtg.sim.rollout import run_episodes, tune_blind
    from lerobot_lvtg.sim.trace import write_trace

    seeds = range(cfg.seed, cfg.seed + cfg.n_episodes)
    extra = {}
    trace = [] if cfg.trace_path else None
    if cfg.controller == "policy":
        latencies = []
        results = evaluate_policy(cfg, seeds, trace, latencies)
        extra["select_action_latency_ms"] = latency_summary(latencies)
        name = f"policy ({cfg.policy.type})"
    elif cfg.controller == "expert":
        settings, details = {}, []
        if cfg.touch_refresh_steps > 1:
            extra["touch_refresh_steps"] = cfg.touch_refresh_steps
            details.append(f"touch every {cfg.touch_refresh_steps}")
        if cfg.expert_position_error is not None:
            settings["position_error"] = cfg.expert_position_error
            details.append(f"position error {cfg.expert_position_error * 1000:.1f} mm")
        if cfg.expert_centre_by_touch is not None:
            settings["centre_by_touch"] = cfg.expert_centre_by_touch
            if not cfg.expert_centre_by_touch:
                details.append("no touch centring")
        if cfg.expert_grip_control is not None:
            settings["grip_control"] = cfg.expert_grip_control
            details.append(f"{cfg.expert_grip_control} grip")
        extra.update({f"expert_{k}": v for k, v in settings.items()})
        results = run_episodes(
            cfg.env.task,
            "expert",
            seeds,
            touch_refresh_steps=cfg.touch_refresh_steps,
            trace=trace,
            **settings,
        )
        name = f"expert ({', '.join(details) or 'touch'})"
    else:
        value = cfg.blind_value
        if value is None:
            tune = range(cfg.seed + 5_000_000, cfg.seed + 5_000_000 + cfg.blind_tune_episodes)
            value, rates = tune_blind(cfg.env.task, tune)
            extra["blind_tuning"] = {str(k): v for k, v in rates.items()}
        extra["blind_value"] = value
        results = run_episodes(cfg.env.task, "blind", seeds, blind_value=value, trace=trace)
        name = f"blind ({value * 1000:.1f} mm)"
    metrics = {"task": cfg.env.task, "controller": cfg.controller, **episode_metrics(results), **extra}
    print(f"lvtg_sim task {cfg.env.task!r}, seeds {cfg.seed}..{cfg.seed + cfg.n_episodes - 1}")
    print(format_metrics(name, metrics))
    if "select_action_latency_ms" in metrics:
        lat = metrics["select_action_latency_ms"]
        print(f"select_action: median {lat['median']:.1f} ms, p90 {lat['p90']:.1f} ms, max {lat['max']:.1f} ms "
              f"over {lat['calls']} calls on {lat['torch_threads']} torch threads")  # fmt: skip
    if cfg.output_path:
        out = Path(cfg.output_path)
        payload = {**metrics, "per_episode": [asdict(r) for r in results]}
        write_json_atomic(out, payload, default=float)  # NaN (no successful episode) is written as null
    if trace is not None:
        write_trace(cfg.trace_path, trace)
    return metrics


@parser.wrap()
def sim_eval_cli(cfg: SimEvalConfig) -> None:
    init_logging()
    logging.info("evaluating %s on lvtg_sim/%s", cfg.controller, cfg.env.task)
    run(cfg)


@command("lvtg-sim-eval")
def main() -> None:
    sim_eval_cli()


if __name__ == "__main__":
    main()

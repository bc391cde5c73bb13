"""Running scripted controllers in the sim: one episode to arrays, batches of outcomes, blind tuning."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_lvtg.sim.action_noise import ActionNoise
from lerobot_lvtg.sim.constants import SIM_FPS
from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.experts import BLIND, make_blind, make_expert
from lerobot_lvtg.sim.trace import step_record


@dataclass
class EpisodeResult:
    """Outcome of one episode (the paper's per-trial metrics)."""

    seed: int
    success: bool
    steps: int
    slip_count: int
    damage_count: int
    failure: str
    params: dict = field(default_factory=dict)

    @classmethod
    def from_info(cls, seed: int, info: dict, params: dict) -> EpisodeResult:
        """The result of an episode from the env's last `info` and the task's hidden parameters."""
        return cls(
            seed=int(seed), success=bool(info["is_success"]), steps=int(info["step"]),
            slip_count=int(info["slip_count"]), damage_count=int(info["damage_count"]), failure=info["failure"],
            params=dict(params),
        )  # fmt: skip

    @property
    def duration_s(self) -> float:
        return self.steps / SIM_FPS


def make_controller(
    env: LVTGSimEnv,
    controller: str,
    seed: int,
    blind_value: float | None = None,
    touch_refresh_steps: int = 1,
    **expert_settings,
):
    """A scripted controller for `env`'s task; `expert_settings` go to `make_expert`."""
    rng = np.random.default_rng([seed, 7])
    if controller == "expert":
        return make_expert(env.sim_task, rng, touch_refresh_steps, **expert_settings)
    if controller == "blind":
        if expert_settings:
            raise ValueError(
                f"{sorted(expert_settings)} apply to the expert only, not to the blind controller"
            )
        if blind_value is None:
            raise ValueError("the blind controller needs `blind_value` (see `tune_blind`)")
        return make_blind(env.sim_task, blind_value, rng)
    raise ValueError(f"`controller` must be 'expert' or 'blind', got {controller!r}")


def run_episode(env: LVTGSimEnv, controller: str, seed: int, blind_value: float | None = None,
                record: bool = False, touch_refresh_steps: int = 1, trace: list[dict] | None = None,
                action_noise: ActionNoise | None = None,
                **expert_settings) -> tuple[EpisodeResult, dict | None]:  # fmt: skip
    """Run one scripted episode; with `record`, also return the frames (observation before each action);
    with `trace` (a list), append every step's `step_record` to it (with the executed action).

    With `action_noise`, the env executes each command plus the episode's noise, and the frames record
    the controller's own command (see `ActionNoise`).

    `touch_refresh_steps` > 1 runs the expert with stale touch (`lerobot_lvtg.sim.experts.StaleTouch`);
    `expert_settings` (`position_error`, `centre_by_touch`) go to `make_expert`.

    Returns:
        The result, and (if `record`) `{"agent_pos": (T, 4), "action": (T, 4), "pixels": {cam: (T, H, W, 3)}}`.
    """
    obs, info = env.reset(seed=seed)
    ctl = make_controller(env, controller, seed, blind_value, touch_refresh_steps, **expert_settings)
    ctl.reset()
    noise = None if action_noise is None else action_noise.samples(seed)
    states, actions, pixels = [], [], []
    while True:
        action = ctl.act()
        if record:
            states.append(obs["agent_pos"])
            actions.append(np.asarray(action, np.float32))
            pixels.append(obs.get("pixels", {}))
        if noise is not None:
            action = (action + next(noise)).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        if trace is not None:
            trace.append(step_record(seed, action, obs, info, env))
        if terminated or truncated:
            break
    result = EpisodeResult.from_info(seed, info, env.sim_task.params)
    if not record:
        return result, None
    frames = {"agent_pos": np.stack(states), "action": np.stack(actions)}
    if pixels and pixels[0]:
        frames["pixels"] = {k: np.stack([p[k] for p in pixels]) for k in pixels[0]}
    return result, frames


def run_episodes(
    task: str,
    controller: str,
    seeds,
    blind_value: float | None = None,
    touch_refresh_steps: int = 1,
    trace: list[dict] | None = None,
    **expert_settings,
) -> list[EpisodeResult]:
    """Outcomes of a controller over seeds, without rendering (state-only env: fast); with `trace` (a
    list), every step's `lerobot_lvtg.sim.trace.step_record` is appended to it."""
    env = LVTGSimEnv(task, obs_type="agent_pos")
    try:
        episodes = (
            run_episode(
                env,
                controller,
                int(s),
                blind_value,
                touch_refresh_steps=touch_refresh_steps,
                trace=trace,
                **expert_settings,
            )
            for s in seeds
        )
        return [result for result, _ in episodes]
    finally:
        env.close()


def tune_blind(task: str, seeds) -> tuple[float, dict[float, float]]:
    """The best touch-blind constant (squeeze / pressing depth) over its grid on `seeds`.

    Returns:
        The best value and the success rate of every grid value.
    """
    grid = BLIND[task].grid
    rates = {}
    for value in grid:
        results = run_episodes(task, "blind", seeds, blind_value=float(value))
        rates[float(value)] = float(np.mean([r.success for r in results]))
    best = max(rates, key=lambda v: (rates[v], -abs(v - grid[len(grid) // 2])))
    return best, rates

"""Running a trained LeRobot policy in the sim: evaluation episodes, and episodes the expert labels (DAgger).

A scripted expert only ever visits its own states, so a policy trained on its demos meets states no demo
shows (a grip a little too tight, a hand drifting while lifting) and its errors compound. With
`expert_labels`, the task's expert runs beside the policy: in every state the policy reaches it computes the
command it would give taking over there (`Controller.take_over`), and the episode is recorded with those
commands as its actions. Training on such episodes is DAgger (Ross et al., 2011).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from lerobot_lvtg.sim.env import LVTGSimEnv
from lerobot_lvtg.sim.rollout import EpisodeResult, make_controller
from lerobot_lvtg.sim.trace import step_record
from lerobot_lvtg.utils.paths import require_safetensors_file


class SimPolicy:
    """A trained policy with its pre/post-processors and the env's, run the way `lerobot-eval` runs it.

    Every call's `select_action` wall time is appended to `select_action_seconds`: the latency a
    reactive policy has to keep under the control period, measured in the loop it runs in (between calls
    the sim steps and renders, as a robot reads its cameras).

    Args:
        policy_cfg: The checkpoint's config (`PreTrainedConfig.from_pretrained`, `pretrained_path` set).
        env_cfg: The sim env's config (`LVTGSimEnvConfig`).
    """

    def __init__(self, policy_cfg, env_cfg):
        from lerobot.envs.factory import make_env_pre_post_processors
        from lerobot.policies.factory import make_policy, make_pre_post_processors

        weights = Path(policy_cfg.pretrained_path) / "model.safetensors"
        if weights.parent.is_dir():
            require_safetensors_file(weights, "policy.path")
        self.policy = make_policy(cfg=policy_cfg, env_cfg=env_cfg)
        self.policy.eval()
        self.pre, self.post = make_pre_post_processors(
            policy_cfg=policy_cfg, pretrained_path=policy_cfg.pretrained_path,
            preprocessor_overrides={"device_processor": {"device": str(self.policy.config.device)}},
        )  # fmt: skip
        self.env_pre, self.env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy_cfg)
        self.select_action_seconds: list[float] = []

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: dict, task_description: str) -> np.ndarray:
        """The policy's absolute command [x, y, z, grip] for one env observation."""
        import torch
        from lerobot.envs.utils import preprocess_observation

        batched = {"agent_pos": obs["agent_pos"][None]}
        if "pixels" in obs:
            batched["pixels"] = {k: v[None] for k, v in obs["pixels"].items()}
        observation = preprocess_observation(batched)
        observation["task"] = [task_description]
        observation = self.pre(self.env_pre(observation))
        with torch.inference_mode():
            start = time.perf_counter()
            action = self.policy.select_action(observation)
            self.select_action_seconds.append(time.perf_counter() - start)
        return self.env_post({"action": self.post(action)})["action"].squeeze(0).cpu().numpy()


def run_policy_episode(
    env: LVTGSimEnv,
    policy: SimPolicy,
    seed: int,
    trace: list[dict] | None = None,
    expert_labels: bool = False,
    expert_mix: float = 0.0,
    **expert_settings,
) -> tuple[EpisodeResult, dict | None]:
    """One episode driven by `policy`; with `trace` (a list), every step's `step_record` is appended.

    With `expert_labels`, also return the episode's frames (the observation before each step) with the
    expert's command in each visited state as the action: `{"agent_pos", "action", "pixels"}` as
    `run_episode(record=True)` returns them. `expert_mix` is the probability that a step executes the
    expert's command instead of the policy's (DAgger's beta; 1 reproduces the expert's own episode).
    `expert_settings` go to `make_expert` (e.g. `grip_control`).
    """
    if not 0.0 <= expert_mix <= 1.0:
        raise ValueError(f"`expert_mix` must be in [0, 1], got {expert_mix}")
    obs, info = env.reset(seed=int(seed))
    policy.reset()
    expert = None
    if expert_labels:
        # The demos' per-episode draws for this seed.
        expert = make_controller(env, "expert", int(seed), **expert_settings)
        expert.reset()
    mix_rng = np.random.default_rng([int(seed), 11])
    states, labels, pixels = [], [], []
    while True:
        command = policy.act(obs, env.task_description)
        if expert is not None:
            label = np.asarray(expert.act(), np.float32)
            states.append(obs["agent_pos"])
            labels.append(label)
            pixels.append(obs.get("pixels", {}))
            if expert_mix > 0 and mix_rng.random() < expert_mix:
                command = label
        obs, _, terminated, truncated, info = env.step(command)
        if expert is not None:
            expert.take_over(command)
        if trace is not None:
            trace.append(step_record(seed, command, obs, info, env))
        if terminated or truncated:
            break
    result = EpisodeResult.from_info(seed, info, env.sim_task.params)
    if expert is None:
        return result, None
    frames = {"agent_pos": np.stack(states), "action": np.stack(labels)}
    if pixels and pixels[0]:
        frames["pixels"] = {k: np.stack([p[k] for p in pixels]) for k in pixels[0]}
    return result, frames

"""Simulator throughput: env steps/s with every camera (vs state-only physics, the baseline in the same
run), and `lvtg-sim-generate` episodes/min with 1 and 2 worker processes.

    python benchmarks/bench_sim.py [--steps 300] [--episodes 6]

Writes benchmarks/results/sim.json. Timings on a shared 2-core machine are noisy: medians of repeats.
"""

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results" / "sim.json"


def env_steps_per_second(
    task: str, obs_type: str, steps: int, wrist: bool = False, repeats: int = 3
) -> float:
    from lerobot_lvtg.sim.env import LVTGSimEnv
    from lerobot_lvtg.sim.experts import make_expert

    env = LVTGSimEnv(task, obs_type=obs_type, wrist=wrist)
    rates = []
    for r in range(repeats):
        env.reset(seed=r)
        ctl = make_expert(env.sim_task, np.random.default_rng(r))
        ctl.reset()
        env.step(ctl.act())  # first render builds the GL context: not timed
        t0 = time.perf_counter()
        n = 0
        while n < steps:
            _, _, term, trunc, _ = env.step(ctl.act())
            n += 1
            if term or trunc:
                env.reset(seed=r + 100 + n)
                ctl = make_expert(env.sim_task, np.random.default_rng(n))
                ctl.reset()
        rates.append(n / (time.perf_counter() - t0))
    env.close()
    return statistics.median(rates)


def generator_episodes_per_minute(workers: int, episodes: int) -> float:
    from lerobot_lvtg.scripts.lvtg_sim_generate import GenerateDatasetConfig, SimGenerateConfig, generate
    from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig

    tmp = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    try:
        cfg = SimGenerateConfig(
            env=LVTGSimEnvConfig(task="fragile_grasp"),
            dataset=GenerateDatasetConfig(
                repo_id="local/bench_sim", root=str(tmp / "ds"), num_episodes=episodes
            ),
            num_workers=workers,
        )
        t0 = time.perf_counter()
        generate(cfg)
        return episodes / (time.perf_counter() - t0) * 60
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--episodes", type=int, default=6)
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    rows = {}
    for task in ("fragile_grasp", "wipe", "pour"):
        state = env_steps_per_second(task, "agent_pos", args.steps)
        pixels = env_steps_per_second(task, "pixels_agent_pos", args.steps)
        rows[task] = {"state_only_steps_per_s": state, "all_cameras_steps_per_s": pixels,
                      "render_cost_ratio": state / pixels}  # fmt: skip
    rows["fragile_grasp"]["all_cameras_plus_wrist_steps_per_s"] = env_steps_per_second(
        "fragile_grasp", "pixels_agent_pos", args.steps, wrist=True
    )
    gen = {w: generator_episodes_per_minute(w, args.episodes) for w in (1, 2)}
    print(f"{'task':<14} {'state-only steps/s':>18} {'all cameras steps/s':>20} {'ratio':>6}")
    for task, r in rows.items():
        print(f"{task:<14} {r['state_only_steps_per_s']:>18.0f} {r['all_cameras_steps_per_s']:>20.0f} "
              f"{r['render_cost_ratio']:>6.1f}")  # fmt: skip
    print(
        f"fragile_grasp + wrist camera: {rows['fragile_grasp']['all_cameras_plus_wrist_steps_per_s']:.0f} steps/s"
    )
    print(f"generator (fragile_grasp, {args.episodes} episodes incl. process start-up): "
          f"1 process {gen[1]:.1f} ep/min, 2 processes {gen[2]:.1f} ep/min (x{gen[2] / gen[1]:.2f})")  # fmt: skip
    result = {
        "command": "python benchmarks/bench_sim.py " + " ".join(sys.argv[1:]),
        "cameras": "front 96x96 RGB + 2 tactile (raw 96x128 rendered, rectified to 48x64)",
        "env": rows,
        "generator_episodes_per_min": {str(k): v for k, v in gen.items()},
        "generator_episodes": args.episodes,
        "cpu_count": os.cpu_count(),
    }
    from lerobot_lvtg.utils.io import write_json_atomic

    write_json_atomic(RESULTS, result)
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()

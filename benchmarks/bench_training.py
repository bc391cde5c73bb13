"""Where an `act_lvtg` training step's time goes on CPU, against its FLOP floor, and what `lvtg-train` saves.

On a small simulated demo dataset (`lvtg-sim-generate`, fragile_grasp: 96x96 RGB as AV1 video, two 48x64
tactile PNGs), with the sim protocol's model (`act_lvtg` dim 128, chunk 20, batch 8, the `raw` and `none`
modes), it measures, medians over interleaved rounds:

* data: one batch from `LeRobotDataset` (video decoded by torchcodec, and by pyav), and from
  `InMemoryLeRobotDataset` (what `lvtg-train` uses), each through LeRobot's preprocessor;
* compute: the forward pass, the backward pass and the optimiser step of the policy;
* the floor: the step's FLOPs (torch's FLOP counter, forward + backward) over a measured matmul rate;

and prints the whole step before (stock `lerobot-train`'s data path) and now (`lvtg-train`), with ratios.

    python benchmarks/bench_training.py            # ~3 minutes on 2 cores; writes results/training.json
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "training.json"
POLICY = {
    "dim_model": 128, "n_heads": 4, "dim_feedforward": 256, "n_encoder_layers": 2, "n_decoder_layers": 1,
    "n_vae_encoder_layers": 1, "latent_dim": 16, "chunk_size": 20, "n_action_steps": 1, "temporal_ensemble_coeff": 0.01,
    "pretrained_backbone_weights": None, "push_to_hub": False, "device": "cpu", "relative_action_joints": ["gripper"],
}  # fmt: skip


def _dataset(root: Path, episodes: int) -> Path:
    if not root.exists():
        cmd = [sys.executable, "-m", "lerobot_lvtg.scripts.lvtg_sim_generate", "--env.task=fragile_grasp",
               "--dataset.repo_id=local/bench_training", f"--dataset.root={root}",
               f"--dataset.num_episodes={episodes}", "--num_workers=2"]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    return root


def _matmul_gflops(torch) -> float:
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    a @ b
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(5):
            a @ b
        times.append((time.perf_counter() - t0) / 5)
    return 2 * 1024**3 / min(times) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--batch_size", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--work_dir", type=Path, default=Path(tempfile.gettempdir()) / "lvtg_bench_training")
    args = ap.parse_args()

    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from torch.utils.flop_counter import FlopCounterMode

    import lerobot_lvtg  # noqa: F401
    from lerobot_lvtg.datasets.in_memory import InMemoryLeRobotDataset
    from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
    from lerobot_lvtg.utils.io import write_json_atomic

    torch.set_num_threads(args.threads)
    root = _dataset(args.work_dir / "fragile_grasp", args.episodes)
    delta = {"action": [i / 25 for i in range(POLICY["chunk_size"])]}
    sources = {
        "LeRobotDataset (torchcodec)": LeRobotDataset("local/bench_training", root=root, delta_timestamps=delta,
                                                      video_backend="torchcodec"),
        "LeRobotDataset (pyav)": LeRobotDataset("local/bench_training", root=root, delta_timestamps=delta,
                                                video_backend="pyav"),
    }  # fmt: skip
    t0 = time.perf_counter()
    sources["InMemoryLeRobotDataset"] = InMemoryLeRobotDataset(sources["LeRobotDataset (torchcodec)"])
    decode_once_s = time.perf_counter() - t0
    meta = sources["InMemoryLeRobotDataset"].meta
    g = torch.Generator().manual_seed(0)

    def batch_from(dataset):
        rows = torch.randint(len(dataset), (args.batch_size,), generator=g).tolist()
        return torch.utils.data.default_collate([dataset[i] for i in rows])

    results = {"settings": {**vars(args), "work_dir": str(args.work_dir), "policy": POLICY}, "modes": {}}
    gflops = _matmul_gflops(torch)
    results["matmul_gflops"] = gflops
    results["decode_once_s"] = decode_once_s
    for mode in ("raw", "none"):
        cfg = ACTLVTGConfig(tactile_mode=mode, **POLICY)
        policy = make_policy(cfg, ds_meta=meta)
        pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
        optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-5)
        policy.train()
        sample = pre(batch_from(sources["InMemoryLeRobotDataset"]))
        with FlopCounterMode(display=False) as counter:
            loss, _ = policy.forward(sample)
            loss.backward()
        flops = counter.get_total_flops()
        optimizer.zero_grad()
        timings = {name: [] for name in (*sources, "forward", "backward", "optimizer")}
        for _ in range(args.rounds):
            for name, dataset in sources.items():
                t0 = time.perf_counter()
                batch = pre(batch_from(dataset))
                timings[name].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            loss, _ = policy.forward(batch)
            t1 = time.perf_counter()
            loss.backward()
            t2 = time.perf_counter()
            optimizer.step()
            optimizer.zero_grad()
            t3 = time.perf_counter()
            timings["forward"].append(t1 - t0)
            timings["backward"].append(t2 - t1)
            timings["optimizer"].append(t3 - t2)
        med = {k: statistics.median(v) for k, v in timings.items()}
        compute = med["forward"] + med["backward"] + med["optimizer"]
        floor = flops / (gflops * 1e9)
        before = med["LeRobotDataset (pyav)"] + compute
        now = med["InMemoryLeRobotDataset"] + compute
        results["modes"][mode] = {
            "median_s": med, "compute_s": compute, "flops": flops, "flop_floor_s": floor,
            "step_before_s": before, "step_now_s": now, "speedup": before / now, "now_vs_floor": now / floor,
            "step_before_torchcodec_s": med["LeRobotDataset (torchcodec)"] + compute,
        }  # fmt: skip
    print(
        f"matmul {gflops:.1f} GFLOP/s ({args.threads} threads); decoding the dataset once: {decode_once_s:.1f} s"
    )
    print(f"{'mode':<6}{'stage':<32}{'median s':>10}")
    for mode, r in results["modes"].items():
        for stage, value in r["median_s"].items():
            print(f"{mode:<6}{stage:<32}{value:>10.4f}")
        print(
            f"{mode:<6}{'FLOP floor (fwd + bwd)':<32}{r['flop_floor_s']:>10.4f}  ({r['flops'] / 1e9:.1f} GFLOP)"
        )
        print(f"{mode:<6}{'step before (pyav data)':<32}{r['step_before_s']:>10.4f}")
        print(f"{mode:<6}{'step now (in memory)':<32}{r['step_now_s']:>10.4f}  x{r['speedup']:.2f} faster, "
              f"{r['now_vs_floor']:.2f}x the floor")  # fmt: skip
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(RESULTS, results)
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()

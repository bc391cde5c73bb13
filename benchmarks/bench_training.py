"""Where an `act_lvtg` training step's time goes on CPU, against its FLOP floor, and what `lvtg-train` saves.

On a small simulated demo dataset (`lvtg-sim-generate`, fragile_grasp: 96x96 RGB as AV1 video, two 48x64
tactile PNGs), with the sim protocol's model (`act_lvtg` dim 128, chunk 20, batch 8, the `raw` and `none`
modes), it measures, medians over interleaved rounds:

* data: one batch from `LeRobotDataset` (video decoded by torchcodec, and by pyav), and from
  `InMemoryLeRobotDataset` (what `lvtg-train` uses), each through LeRobot's preprocessor;
* compute: the forward pass, the backward pass and the optimiser step of the policy;
* the floor: the step's FLOPs (torch's FLOP counter, forward + backward) over a measured matmul rate;

and prints the whole step before (stock `lerobot-train`'s data path) and now (`lvtg-train`), with ratios.
The optimiser step is timed twice: LeRobot's `AdamWConfig` (PyTorch's per-tensor loop on CPU) and the fused
kernel `act_lvtg`'s training preset uses (`FusedAdamWConfig`).

Then the throughput of whole training steps in separate processes (`raw` mode, in-memory data): one process
with all the threads against one single-threaded process per core running at the same time, which is how
`benchmarks/bench_sim_protocol.py --jobs=2` trains two variants at once.

    python benchmarks/bench_training.py            # ~4 minutes on 2 cores; writes results/training.json
"""

from __future__ import annotations

import argparse
import json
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


def _train_steps(root: Path, threads: int, steps: int, batch_size: int) -> float:
    """Seconds per whole `raw` training step (in-memory batch, preprocessor, fused AdamW) in this process."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import lerobot_lvtg  # noqa: F401
    from lerobot_lvtg.datasets.in_memory import InMemoryLeRobotDataset
    from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig

    torch.set_num_threads(threads)
    delta = {"action": [i / 25 for i in range(POLICY["chunk_size"])]}
    dataset = InMemoryLeRobotDataset(
        LeRobotDataset("local/bench_training", root=root, delta_timestamps=delta)
    )
    cfg = ACTLVTGConfig(tactile_mode="raw", **POLICY)
    policy = make_policy(cfg, ds_meta=dataset.meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    optimizer = cfg.get_optimizer_preset().build(policy.get_optim_params())
    policy.train()
    g = torch.Generator().manual_seed(0)
    warmup = 3
    for i in range(warmup + steps):
        if i == warmup:
            t0 = time.perf_counter()
        rows = torch.randint(len(dataset), (batch_size,), generator=g).tolist()
        loss, _ = policy.forward(pre(torch.utils.data.default_collate([dataset[r] for r in rows])))
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
    return (time.perf_counter() - t0) / steps


def _throughput(args, root: Path) -> dict:
    """Training steps per second of one process with `args.threads` threads, and of `args.threads`
    single-threaded processes started together (each on the same work)."""

    def launch(threads: int) -> subprocess.Popen:
        env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
        cmd = [sys.executable, __file__, f"--worker_steps={args.throughput_steps}", f"--threads={threads}",
               f"--batch_size={args.batch_size}", f"--work_dir={args.work_dir}"]  # fmt: skip
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)

    def step_seconds(procs: list[subprocess.Popen]) -> list[float]:
        outs = [p.communicate()[0] for p in procs]
        if any(p.returncode for p in procs):
            raise RuntimeError("a throughput worker failed")
        return [json.loads(o.strip().splitlines()[-1])["step_s"] for o in outs]

    one = step_seconds([launch(args.threads)])
    many = step_seconds([launch(1) for _ in range(args.threads)])
    single = 1.0 / one[0]
    parallel = sum(1.0 / s for s in many)
    return {
        "processes_x_threads": {f"1x{args.threads}": [1 / s for s in one], f"{args.threads}x1": [1 / s for s in many]},
        "steps_per_s_one_process": single, "steps_per_s_parallel": parallel, "parallel_vs_one": parallel / single,
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--batch_size", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--work_dir", type=Path, default=Path(tempfile.gettempdir()) / "lvtg_bench_training")
    ap.add_argument("--throughput_steps", type=int, default=30, help="timed steps per throughput process")
    ap.add_argument("--worker_steps", type=int, help=argparse.SUPPRESS)  # one throughput process
    args = ap.parse_args()
    if args.worker_steps:
        root = args.work_dir / "fragile_grasp"
        print(json.dumps({"step_s": _train_steps(root, args.threads, args.worker_steps, args.batch_size)}))
        return

    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.optim.optimizers import AdamWConfig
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
        # LeRobot's AdamW (a loop over the tensors on CPU) and the fused kernel of act_lvtg's preset.
        optimizers = {
            "optimizer (AdamWConfig)": AdamWConfig(lr=1e-5).build(policy.get_optim_params()),
            "optimizer (fused)": cfg.get_optimizer_preset().build(policy.get_optim_params()),
        }
        policy.train()
        sample = pre(batch_from(sources["InMemoryLeRobotDataset"]))
        with FlopCounterMode(display=False) as counter:
            loss, _ = policy.forward(sample)
            loss.backward()
        flops = counter.get_total_flops()
        policy.zero_grad()
        timings = {name: [] for name in (*sources, "forward", "backward", *optimizers)}
        for _ in range(args.rounds):
            for name, dataset in sources.items():
                t0 = time.perf_counter()
                batch = pre(batch_from(dataset))
                timings[name].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            loss, _ = policy.forward(batch)
            t1 = time.perf_counter()
            loss.backward()
            timings["forward"].append(t1 - t0)
            timings["backward"].append(time.perf_counter() - t1)
            for name, optimizer in optimizers.items():  # both step from the same gradients
                t0 = time.perf_counter()
                optimizer.step()
                timings[name].append(time.perf_counter() - t0)
            policy.zero_grad()
        med = {k: statistics.median(v) for k, v in timings.items()}
        compute = med["forward"] + med["backward"] + med["optimizer (fused)"]
        floor = flops / (gflops * 1e9)
        # Before: stock lerobot-train (pyav video decoding, LeRobot's AdamW); now: lvtg-train, fused AdamW.
        before = (
            med["LeRobotDataset (pyav)"] + compute - med["optimizer (fused)"] + med["optimizer (AdamWConfig)"]
        )
        now = med["InMemoryLeRobotDataset"] + compute
        results["modes"][mode] = {
            "median_s": med, "compute_s": compute, "flops": flops, "flop_floor_s": floor,
            "step_before_s": before, "step_now_s": now, "speedup": before / now, "now_vs_floor": now / floor,
            "optimizer_speedup": med["optimizer (AdamWConfig)"] / med["optimizer (fused)"],
            "step_before_torchcodec_s": before - med["LeRobotDataset (pyav)"] + med["LeRobotDataset (torchcodec)"],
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
    del sources, policy, optimizers
    results["throughput"] = tp = _throughput(args, root)
    print(f"raw training throughput: one process x {args.threads} threads {tp['steps_per_s_one_process']:.2f} "
          f"steps/s; {args.threads} processes x 1 thread {tp['steps_per_s_parallel']:.2f} steps/s together "
          f"(x{tp['parallel_vs_one']:.2f})")  # fmt: skip
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(RESULTS, results)
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()

"""The paper's protocol, end to end on the simulated LVTG tasks (issue 7, "The paper's table, measured").

For every task and seed: generate expert demos (`lvtg-sim-generate`), pretrain the visuo-tactile encoder on
them (`lvtg-pretrain`), train the three `act_lvtg` variants with identical data, steps and batch size
(`lerobot-train --policy.tactile_mode=none|raw|pretrained`), evaluate each on the same evaluation seeds
(`lvtg-sim-eval`, disjoint from the demo seeds), and write the table (per task and the average; mean and
spread over seeds) to benchmarks/results/sim_protocol.json and .md, next to the expert and the best
touch-blind constant. Whatever it shows is reported as is.

    python benchmarks/bench_sim_protocol.py                 # preset "smoke": pipeline check, minutes
    python benchmarks/bench_sim_protocol.py --preset small  # ~ the README's small-budget table
    python benchmarks/bench_sim_protocol.py --preset full   # the benchmark: 3 seeds, 200 demos, 50 evals
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"
TASKS = ("fragile_grasp", "wipe", "pour")
VARIANTS = ("none", "raw", "pretrained")
PRESETS = {
    # demos per task, encoder steps, policy steps, eval episodes, seeds, tasks
    "smoke": {"demos": 4, "pretrain_steps": 4, "train_steps": 4, "eval_episodes": 2, "seeds": [0], "tasks": ["fragile_grasp"]},
    "small": {"demos": 20, "pretrain_steps": 200, "train_steps": 300, "eval_episodes": 20, "seeds": [0], "tasks": list(TASKS)},
    "full": {"demos": 200, "pretrain_steps": 3000, "train_steps": 20000, "eval_episodes": 50, "seeds": [0, 1, 2],
                 "tasks": list(TASKS)},
}  # fmt: skip
# Small ACT (the paper's is dim 512, 4 encoder layers: far beyond 2 CPU cores).
POLICY_ARGS = [
    "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
    "--policy.dim_model=128", "--policy.n_heads=4", "--policy.dim_feedforward=256", "--policy.n_encoder_layers=2",
    "--policy.n_decoder_layers=1", "--policy.n_vae_encoder_layers=1", "--policy.latent_dim=16",
    "--policy.chunk_size=20", "--policy.n_action_steps=10", "--policy.optimizer_lr=1e-4",
    "--policy.optimizer_lr_backbone=1e-4",
]  # fmt: skip


def run(cmd: list[str], log: Path) -> float:
    """Run one pipeline command, logging its output; returns its wall time (s)."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    t0 = time.perf_counter()
    with open(log, "a") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        out = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"command failed (rc={out.returncode}), see {log}: {' '.join(cmd)}")
    return time.perf_counter() - t0


def py(module: str) -> list[str]:
    return [sys.executable, "-m", module]


def one_seed(task: str, seed: int, p: dict, work: Path, log: Path, batch: int) -> dict:
    """Demos -> encoder -> three policies -> evaluation, for one task and seed."""
    root = work / f"{task}_s{seed}"
    ds = root / "demos"
    timings = {}
    timings["generate"] = run(py("lerobot_lvtg.scripts.lvtg_sim_generate") + [
        f"--env.task={task}", f"--dataset.repo_id=local/sim_{task}_s{seed}", f"--dataset.root={ds}",
        f"--dataset.num_episodes={p['demos']}", f"--seed={seed * 100_000}", "--num_workers=2",
    ], log)  # fmt: skip
    enc_dir = root / "encoder"
    timings["pretrain"] = run(py("lerobot_lvtg.scripts.lvtg_pretrain") + [
        f"--dataset.repo_id=local/sim_{task}_s{seed}", f"--dataset.root={ds}", f"--output_dir={enc_dir}",
        f"--steps={p['pretrain_steps']}", f"--batch_size={max(batch, 8)}", "--num_workers=0",
        f"--save_freq={p['pretrain_steps']}", "--encoder.state_dim=4", "--encoder.embed_dim=64",
        "--wandb.enable=false", "--progress_bar=false", f"--seed={seed}",
    ], log)  # fmt: skip
    encoder = enc_dir / "checkpoints" / "last" / "pretrained_model"
    rows = {}
    for variant in VARIANTS:
        out = root / f"policy_{variant}"
        extra = [f"--policy.tactile_encoder_path={encoder}"] if variant == "pretrained" else []
        timings[f"train_{variant}"] = run(py("lerobot.scripts.lerobot_train") + [
            "--policy.type=act_lvtg", f"--policy.tactile_mode={variant}", *POLICY_ARGS, *extra,
            f"--dataset.repo_id=local/sim_{task}_s{seed}", f"--dataset.root={ds}", "--num_workers=0",
            f"--batch_size={batch}", f"--steps={p['train_steps']}", f"--save_freq={p['train_steps']}",
            f"--log_freq={max(1, p['train_steps'] // 10)}", "--wandb.enable=false", f"--seed={seed}",
            f"--output_dir={out}",
        ], log)  # fmt: skip
        metrics_file = root / f"eval_{variant}.json"
        timings[f"eval_{variant}"] = run(py("lerobot_lvtg.scripts.lvtg_sim_eval") + [
            f"--policy.path={out / 'checkpoints' / 'last' / 'pretrained_model'}", "--policy.device=cpu",
            f"--env.task={task}", f"--n_episodes={p['eval_episodes']}", f"--output_path={metrics_file}",
        ], log)  # fmt: skip
        metrics = json.loads(metrics_file.read_text())
        metrics.pop("per_episode", None)
        rows[variant] = metrics
    for controller in ("expert", "blind"):
        metrics_file = root / f"eval_{controller}.json"
        run(py("lerobot_lvtg.scripts.lvtg_sim_eval") + [
            f"--controller={controller}", f"--env.task={task}", f"--n_episodes={p['eval_episodes']}",
            f"--blind_tune_episodes={max(10, p['eval_episodes'])}", f"--output_path={metrics_file}",
        ], log)  # fmt: skip
        metrics = json.loads(metrics_file.read_text())
        metrics.pop("per_episode", None)
        rows[controller] = metrics
    return {"rows": rows, "timings_s": timings}


def aggregate(values: list[float]) -> dict:
    finite = [v for v in values if not (isinstance(v, float) and math.isnan(v))]
    if not finite:
        return {"mean": math.nan, "std": math.nan, "n": 0}
    return {"mean": float(np.mean(finite)), "std": float(np.std(finite)), "n": len(finite)}


def table(results: dict, tasks: list[str]) -> tuple[dict, str]:
    controllers = (*VARIANTS, "expert", "blind")
    metrics = ("completion_rate", "duration_s", "slip_count", "damage_count", "efficiency")
    summary = {}
    lines = ["| task | controller | completion | duration (s) | slips | damage | efficiency |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for task in [*tasks, "average"]:
        summary[task] = {}
        for c in controllers:
            if task == "average":
                per_seed = [
                    {m: float(np.nanmean([results[t][s]["rows"][c][m] for t in tasks])) for m in metrics}
                    for s in results[tasks[0]]
                ]
            else:
                per_seed = [results[task][s]["rows"][c] for s in results[task]]
            summary[task][c] = {m: aggregate([float(r[m]) for r in per_seed]) for m in metrics}
            cells = []
            for m in metrics:
                a = summary[task][c][m]
                cells.append(
                    "-"
                    if a["n"] == 0
                    else (f"{a['mean']:.2f} ± {a['std']:.2f}" if a["n"] > 1 else f"{a['mean']:.2f}")
                )
            name = {"none": "ACT (vision)", "raw": "+ tactile", "pretrained": "+ pretraining",
                    "expert": "expert (touch)", "blind": "best blind constant"}[c]  # fmt: skip
            lines.append(f"| {task} | {name} | " + " | ".join(cells) + " |")
    return summary, "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=sorted(PRESETS), default="smoke")
    ap.add_argument("--tasks", nargs="*", choices=TASKS)
    ap.add_argument("--seeds", nargs="*", type=int)
    for key in ("demos", "pretrain_steps", "train_steps", "eval_episodes"):
        ap.add_argument(f"--{key}", type=int, help="override the preset's value")
    ap.add_argument("--batch_size", type=int, default=8)
    ap.add_argument("--work_dir", type=Path, help="keep datasets and checkpoints here (default: a temp dir)")
    args = ap.parse_args()
    p = dict(PRESETS[args.preset])
    if args.tasks:
        p["tasks"] = args.tasks
    if args.seeds:
        p["seeds"] = args.seeds
    overridden = False
    for key in ("demos", "pretrain_steps", "train_steps", "eval_episodes"):
        if getattr(args, key) is not None:
            p[key] = getattr(args, key)
            overridden = True
    name = "custom" if overridden else args.preset
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="lvtg_sim_protocol_"))
    work.mkdir(parents=True, exist_ok=True)
    log = work / "protocol.log"
    t0 = time.perf_counter()
    results = {t: {s: one_seed(t, s, p, work, log, args.batch_size) for s in p["seeds"]} for t in p["tasks"]}
    summary, md = table(results, p["tasks"])
    wall = time.perf_counter() - t0
    header = (f"lvtg_sim protocol, budget {name!r}: {p['demos']} demos/task, encoder {p['pretrain_steps']} "
              f"steps, policies {p['train_steps']} steps (batch {args.batch_size}), {p['eval_episodes']} eval "
              f"episodes, seeds {p['seeds']}; wall {wall / 60:.1f} min on {os.cpu_count()} CPU cores")  # fmt: skip
    print(header)
    print(md)
    payload = {
        "command": "python benchmarks/bench_sim_protocol.py " + " ".join(sys.argv[1:]),
        "preset": name, "budget": p, "batch_size": args.batch_size, "policy_args": POLICY_ARGS,
        "summary": summary, "per_seed": {t: {str(s): r for s, r in v.items()} for t, v in results.items()},
        "wall_s": wall, "table_markdown": md, "header": header,
    }  # fmt: skip
    RESULTS.mkdir(parents=True, exist_ok=True)
    for fname, text in ((f"sim_protocol_{name}.json", json.dumps(payload, indent=2, default=float)),
                        (f"sim_protocol_{name}.md", header + "\n\n" + md + "\n")):  # fmt: skip
        tmp = RESULTS / (fname + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, RESULTS / fname)
    print(f"wrote {RESULTS}/sim_protocol_{name}.json (log: {log})")


if __name__ == "__main__":
    main()

"""The paper's protocol, end to end on the simulated LVTG tasks.

A thin CLI over `lerobot_lvtg.benchmark.sim_protocol`: for every task and seed, generate expert demos
(`lvtg-sim-generate`), pretrain the visuo-tactile encoder on them (`lvtg-pretrain`), train the three
`act_lvtg` variants with identical data, steps and batch size (`lerobot-train
--policy.tactile_mode=none|raw|pretrained`), evaluate each on the same evaluation seeds (`lvtg-sim-eval`,
disjoint from the demo seeds), and write the table (per task and the average; mean and spread over seeds) to
benchmarks/results/sim_protocol_<preset>.json and .md, next to the expert and the best touch-blind constant,
with a second table of each variant's offline action error on held-out demos (and with touch shuffled).
Whatever it shows is reported as is.

    python benchmarks/bench_sim_protocol.py                 # preset "smoke": pipeline check, minutes
    python benchmarks/bench_sim_protocol.py --preset small  # ~ the README's small-budget table
    python benchmarks/bench_sim_protocol.py --preset cpu    # fragile_grasp on 2 CPU cores, < 2 h
    python benchmarks/bench_sim_protocol.py --preset cpu_pour  # pour on 2 CPU cores
    python benchmarks/bench_sim_protocol.py --preset gpu    # fragile_grasp on one H100-class GPU, ~8 min
    python benchmarks/bench_sim_protocol.py --preset full   # the benchmark: 3 seeds, 200 demos, 50 evals
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from lerobot_lvtg.benchmark.sim_protocol import (
    EXTRA_VARIANTS,
    TASKS,
    VARIANTS,
    ProtocolBudget,
    execution_table,
    learning_curve_table,
    plot_learning_curves,
    protocol_tables,
    run_protocol,
)
from lerobot_lvtg.utils.io import write_bytes_atomic, write_json_atomic, write_text_atomic

RESULTS = Path(__file__).parent / "results"
PRESETS = {
    # demos per task, encoder steps, policy steps, eval episodes, seeds, tasks (+ held-out demos, default 10)
    "smoke": {"demos": 4, "pretrain_steps": 4, "train_steps": 4, "eval_episodes": 2, "seeds": [0], "tasks": ["fragile_grasp"],
              "heldout_demos": 2, "curve_points": 2, "curve_episodes": 1},
    "small": {"demos": 20, "pretrain_steps": 200, "train_steps": 300, "eval_episodes": 20, "seeds": [0], "tasks": list(TASKS)},
    # Two variants at a time, one torch thread each: more training steps per second on 2 cores. The demos'
    # executed-command noise (none across the jaws: y noise while gripping crushes the box) leaves the
    # expert completing 33 of 40 (3 crushed, 4 slipped); every state is still labelled with the expert's
    # own command. 0.3 mm on the grip (0.15 before: 39 of 40) puts over-squeezed states and the command
    # that backs out of them in the demos, which is what the policies' crushes on stiff fingers lacked.
    "cpu": {"demos": 40, "pretrain_steps": 600, "train_steps": 3000, "eval_episodes": 50, "seeds": [0],
            "tasks": ["fragile_grasp"], "curve_points": 3, "curve_episodes": 10,
            "execution_modes": ["ensemble:0.01"], "execution_episodes": 20, "execution_variants": ["raw"],
            "demo_action_noise": {"hand_x": 0.003, "hand_z": 0.003, "gripper": 0.0003}, "jobs": 2},
    # Pour: 100 force-servo demos, the gripper from the previous command (offsets about zero) and the
    # policy's weight average, with a window of the last ~800 of 3,000 steps. 53 min for `raw` alone.
    "cpu_pour": {"demos": 100, "pretrain_steps": 600, "train_steps": 3000, "eval_episodes": 50, "seeds": [0],
                 "tasks": ["pour"], "curve_points": 3, "curve_episodes": 10, "expert_grip_control": "servo",
                 "demo_action_noise": {"hand_x": 0.003, "hand_z": 0.003, "gripper": 0.0002},
                 "relative_action_anchor": "previous_action", "relative_action_centred": False,
                 "ema_decay": 0.9995, "ema_warmup_power": 0.9, "jobs": 2},
    # One task on one H100-class GPU in about 8 minutes (sim and rendering stay on the CPU cores): not yet run.
    "gpu": {"demos": 60, "pretrain_steps": 600, "train_steps": 4000, "eval_episodes": 50, "seeds": [0],
            "tasks": ["fragile_grasp"], "batch_size": 32, "pretrain_batch_size": 64, "device": "cuda",
            "demo_action_noise": {"hand_x": 0.003, "hand_z": 0.003, "gripper": 0.0003}, "generate_workers": 8},
    "full": {"demos": 200, "pretrain_steps": 3000, "train_steps": 20000, "eval_episodes": 50, "seeds": [0, 1, 2],
                 "tasks": list(TASKS)},
}  # fmt: skip


def _measuring_args(argv: list[str]) -> list[str]:
    """The command line without `--work_dir` (where the files went does not change what was measured)."""
    kept, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--work_dir":
            skip = True
        elif not arg.startswith("--work_dir="):
            kept.append(arg)
    return kept


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=sorted(PRESETS), default="smoke")
    ap.add_argument("--tasks", nargs="*", choices=TASKS)
    ap.add_argument("--seeds", nargs="*", type=int)
    ap.add_argument("--variants", nargs="*", choices=(*VARIANTS, *EXTRA_VARIANTS))
    for key in ("demos", "heldout_demos", "pretrain_steps", "train_steps", "eval_episodes", "curve_points",
                "curve_episodes", "execution_episodes", "chunk_size", "n_action_steps", "jobs", "dagger_rounds",
                "dagger_episodes"):  # fmt: skip
        ap.add_argument(f"--{key}", type=int, help="override the preset's value")
    ap.add_argument("--temporal_ensemble_coeff", type=float, help="ACT's ensembling coefficient; -1 = off")
    ap.add_argument("--relative_action_joints", nargs="*", help="relative action dims (none: absolute)")
    ap.add_argument("--relative_action_anchor", help="their anchor: state or previous_action")
    ap.add_argument(
        "--relative_action_centred",
        choices=("true", "false"),
        help="standardise their offsets about the mean (true) or about zero (false: a zero output holds)",
    )
    ap.add_argument(
        "--previous_action_token",
        action="store_true",
        default=None,
        help="give the policies the previous command's lead over the state as a token",
    )
    ap.add_argument(
        "--tactile_previous_frame",
        action="store_true",
        default=None,
        help="the raw variant's tactile backbone also sees each frame's change since the previous step",
    )
    ap.add_argument(
        "--reactive_action_joints",
        nargs="*",
        help="action dims left out of the ensembling (none: all ensembled)",
    )
    ap.add_argument(
        "--action_loss_weights",
        type=json.loads,
        help='L1 weights by action name, JSON: {"gripper": 4.0}; {}: none',
    )
    ap.add_argument(
        "--demo_action_noise",
        type=json.loads,
        help='noise std (m) on the commands the demo expert executes, JSON: {"hand_x": 0.003}; {}: none',
    )
    ap.add_argument("--demo_action_noise_correlation", type=float, help="AR(1) coefficient of that noise")
    ap.add_argument(
        "--expert_grip_control",
        choices=("threshold", "servo"),
        help="the grasping experts' grip law (demos, DAgger labels, the expert's row); default: theirs",
    )
    ap.add_argument("--ema_decay", type=float, help="the policies' weight average (-1 = none)")
    ap.add_argument("--ema_warmup_power", type=float, help="how fast that average's window widens")
    ap.add_argument(
        "--inference_int8_encoder",
        choices=("off", "tactile", "all"),
        help="the pretrained variants' frozen-encoder trunks in int8 at inference",
    )
    ap.add_argument("--trainer", choices=("lvtg-train", "lerobot-train"))
    ap.add_argument(
        "--execution_modes", nargs="*", help="e.g. ensemble:0.01 steps:1 steps:5 (final policies)"
    )
    ap.add_argument("--execution_variants", nargs="*", choices=(*VARIANTS, *EXTRA_VARIANTS))
    ap.add_argument("--name", help="results file name (default: the preset, or 'custom' when overridden)")
    ap.add_argument("--batch_size", type=int, help="policy batch size (default: the preset's, else 8)")
    ap.add_argument("--device", help="torch device of the policies (default: the preset's, else cpu)")
    ap.add_argument("--reuse", action="store_true", help="skip stages whose outputs exist in --work_dir")
    ap.add_argument("--work_dir", type=Path, help="keep datasets and checkpoints here (default: a temp dir)")
    args = ap.parse_args()
    p = dict(PRESETS[args.preset])
    if args.tasks:
        p["tasks"] = args.tasks
    if args.seeds:
        p["seeds"] = args.seeds
    overridden = False
    for key in ("demos", "heldout_demos", "pretrain_steps", "train_steps", "eval_episodes", "curve_points",
                "curve_episodes", "execution_episodes", "chunk_size", "n_action_steps", "variants",
                "relative_action_joints", "relative_action_anchor", "previous_action_token", "tactile_previous_frame", "reactive_action_joints", "action_loss_weights", "trainer", "execution_modes",
                "execution_variants", "demo_action_noise", "demo_action_noise_correlation", "dagger_rounds",
                "dagger_episodes", "expert_grip_control", "ema_warmup_power",
                "inference_int8_encoder"):  # fmt: skip
        if getattr(args, key) is not None:
            p[key] = getattr(args, key)
            overridden = True
    if args.relative_action_centred is not None:
        p["relative_action_centred"] = args.relative_action_centred == "true"
        overridden = True
    if args.temporal_ensemble_coeff is not None:
        p["temporal_ensemble_coeff"] = (
            None if args.temporal_ensemble_coeff < 0 else args.temporal_ensemble_coeff
        )
        if p["temporal_ensemble_coeff"] is None and args.reactive_action_joints is None:
            p["reactive_action_joints"] = []  # nothing to leave out of an ensemble that is off
        overridden = True
    if args.ema_decay is not None:
        p["ema_decay"] = None if args.ema_decay < 0 else args.ema_decay
        overridden = True
    name = args.name or ("custom" if overridden else args.preset)
    p["reuse"] = args.reuse
    for key in ("batch_size", "device", "jobs"):  # how the run is executed, not what it measures
        if getattr(args, key) is not None:
            p[key] = getattr(args, key)
    budget = ProtocolBudget(**p)
    p["heldout_demos"] = budget.heldout_demos
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="lvtg_sim_protocol_"))
    log = work / "protocol.log"
    t0 = time.perf_counter()
    results = run_protocol(budget, work, log)
    summary, offline_summary, md = protocol_tables(results, budget)
    md += "\n\nLearning curves (closed loop and held-out gripper error per checkpoint):\n\n"
    curves_md = learning_curve_table(results, budget)
    md += curves_md
    if budget.execution_modes:
        md += "\n\nExecution of the final policies (ACT's temporal ensembling or n actions per chunk):\n\n"
        md += execution_table(results, budget)
    wall = time.perf_counter() - t0
    header = (f"lvtg_sim protocol, budget {name!r}: {p['demos']} demos/task, encoder {p['pretrain_steps']} "
              f"steps, policies {p['train_steps']} steps (batch {budget.batch_size}), {p['eval_episodes']} eval "
              f"episodes, seeds {p['seeds']}; wall {wall / 60:.1f} min on {os.cpu_count()} CPU cores")  # fmt: skip
    print(header)
    print(md)
    payload = {
        "command": "python benchmarks/bench_sim_protocol.py " + " ".join(_measuring_args(sys.argv[1:])),
        "preset": name, "budget": p, "batch_size": budget.batch_size, "policy_args": budget.policy_args(),
        "summary": summary, "offline_summary": offline_summary, "per_seed": {t: {str(s): r for s, r in v.items()} for t, v in results.items()},
        "wall_s": wall, "table_markdown": md, "learning_curve_markdown": curves_md, "header": header,
    }  # fmt: skip
    RESULTS.mkdir(parents=True, exist_ok=True)
    # NaN (no successful episode) is written as null: JSON has no NaN.
    write_json_atomic(RESULTS / f"sim_protocol_{name}.json", payload, default=float)
    write_text_atomic(RESULTS / f"sim_protocol_{name}.md", header + "\n\n" + md + "\n")
    write_bytes_atomic(RESULTS / f"sim_protocol_{name}_curves.png", plot_learning_curves(results, budget))
    print(f"wrote {RESULTS}/sim_protocol_{name}.json, .md and _curves.png (log: {log})")


if __name__ == "__main__":
    main()

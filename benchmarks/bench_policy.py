"""Training-step time, `select_action` latency and peak memory of `act_lvtg` per tactile mode, against
LeRobot's own `act` in the same run, on the same data and dims.

Baselines: `act` given the RGB camera only (vision-only), and `act` given the two tactile images as extra
ordinary cameras (the same number of image streams as `act_lvtg` with touch). Each configuration runs in
its own subprocess for the peak memory (resident on CPU, allocated on CUDA); the timings interleave every
configuration round-robin in one process, so load from other processes hits all of them alike.

Targets: `pretrained` <= 1.3x the step time of `act` with the same number of image streams (the
encoder is frozen: no backward through it), and `pretrained` with the feature cache
(`tactile_cache_features`, steady state once every frame was seen) <= 1.0x vision-only `act`. At
inference, a reactive policy runs `select_action` every control step: every mode under 40 ms (25 fps), and
`pretrained` within 1.3x of `act` with the same image streams; the frozen encoder runs with its batch norms
folded, against the unfolded encoder in the same run, the convolutions channels-last
(`inference_channels_last`), against PyTorch's default layout, and on PyTorch's native kernels
(`inference_native_convolutions`), against oneDNN's, each in the same run. Each `select_action`'s FLOPs
(PyTorch's counter) are set against the rate a large matrix product sustains in the same run: the latency
that the same arithmetic would take at that rate, the floor that kernel work alone can approach. Two
options that change the function are timed beside the defaults, with the largest change they make to one
`select_action` output: the trunks in bfloat16 (`inference_bfloat16_trunks`) and the frozen encoder's
trunks in int8 (`inference_int8_encoder`, quantised with the ranges its training steps recorded).

The interleaved timing runs each `select_action` between training steps, in one process that holds every
case's policy and optimiser. A deployed policy runs it once per control step with nothing as heavy in
between, so each act_lvtg mode (and `act` with the same streams) is also timed as a control loop: alone
in its own process, `--loop_calls` consecutive calls, median and 90th percentile. The 40 ms target is
judged on both.

Usage:

```shell
python benchmarks/bench_policy.py                      # CPU, 2 threads, < 2 minutes
python benchmarks/bench_policy.py --device=cuda --batch_size=64 --height=480 --width=640 --dim_model=512
```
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

RESULTS = Path(__file__).resolve().parent / "results" / "policy.json"
CASES = {
    "act (RGB only)": {"policy": "act", "tactile_as_cameras": False},
    "act (RGB + tactile as cameras)": {"policy": "act", "tactile_as_cameras": True},
    "act_lvtg none": {"policy": "act_lvtg", "tactile_mode": "none"},
    "act_lvtg raw": {"policy": "act_lvtg", "tactile_mode": "raw"},
    "act_lvtg pretrained": {"policy": "act_lvtg", "tactile_mode": "pretrained"},
    "act_lvtg pretrained + cache": {"policy": "act_lvtg", "tactile_mode": "pretrained", "cache": True},
    # Baseline of the batch-norm folding: the frozen encoder run as stored.
    "act_lvtg pretrained, unfolded encoder": {
        "policy": "act_lvtg",
        "tactile_mode": "pretrained",
        "unfolded": True,
    },
    # Baselines of the channels-last inference layout (`inference_channels_last`): PyTorch's default.
    "act_lvtg raw, default layout": {"policy": "act_lvtg", "tactile_mode": "raw", "default_layout": True},
    "act_lvtg pretrained, default layout": {
        "policy": "act_lvtg",
        "tactile_mode": "pretrained",
        "default_layout": True,
    },
    # Baselines of the native inference convolutions (`inference_native_convolutions`): oneDNN's kernels.
    "act_lvtg raw, oneDNN convolutions": {"policy": "act_lvtg", "tactile_mode": "raw", "onednn": True},
    "act_lvtg pretrained, oneDNN convolutions": {
        "policy": "act_lvtg",
        "tactile_mode": "pretrained",
        "onednn": True,
    },
    # The trunks in bfloat16 (`inference_bfloat16_trunks`, off by default: not the same function).
    "act_lvtg none, bfloat16 trunks": {"policy": "act_lvtg", "tactile_mode": "none", "bfloat16": True},
    "act_lvtg raw, bfloat16 trunks": {"policy": "act_lvtg", "tactile_mode": "raw", "bfloat16": True},
    "act_lvtg pretrained, bfloat16 trunks": {
        "policy": "act_lvtg",
        "tactile_mode": "pretrained",
        "bfloat16": True,
    },
    # Without the frozen visual embedding v (`tactile_use_visual_embedding=false`): the RGB frame goes through
    # ACT's backbone only, not also through the encoder's f_v.
    "act_lvtg pretrained, no visual embedding": {
        "policy": "act_lvtg",
        "tactile_mode": "pretrained",
        "no_visual_embedding": True,
    },
    # The frozen encoder's trunks in int8 (`inference_int8_encoder`, off by default: not the same function),
    # quantised with the activation ranges its training steps recorded.
    "act_lvtg pretrained, int8 f_t": {"policy": "act_lvtg", "tactile_mode": "pretrained", "int8": "tactile"},
    "act_lvtg pretrained, int8 f_t and f_v": {
        "policy": "act_lvtg",
        "tactile_mode": "pretrained",
        "int8": "all",
    },
}
BASELINE_CASES = ("unfolded", "default layout", "oneDNN")
OPTION_CASES = ("bfloat16", "no visual embedding", "int8")
INT8_CASES = ("act_lvtg pretrained, int8 f_t", "act_lvtg pretrained, int8 f_t and f_v")
LOOP_CASES = (
    "act (RGB + tactile as cameras)",
    *(
        f"act_lvtg {mode}{suffix}"
        for suffix in ("", ", bfloat16 trunks")
        for mode in ("none", "raw", "pretrained")
    ),
    "act_lvtg pretrained, no visual embedding",
    *INT8_CASES,
)


def _features(args, tactile_as_cameras: bool, with_tactile: bool):
    from lerobot.configs import FeatureType
    from lerobot.configs.types import PolicyFeature
    from lerobot.utils.constants import ACTION, OBS_STATE

    image = PolicyFeature(type=FeatureType.VISUAL, shape=(3, args.height, args.width))
    tactile = PolicyFeature(
        type=FeatureType.VISUAL,
        shape=(3, args.tactile_height or args.height, args.tactile_width or args.width),
    )
    features = {
        "observation.images.front": image,
        OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(7,)),
    }
    if with_tactile:
        # Plain ACT would see the tactile streams under non-tactile names (as extra cameras).
        prefix = "observation.images.cam_" if tactile_as_cameras else "observation.images."
        for finger in ("tactile_left", "tactile_right"):
            features[prefix + finger] = tactile
    return features, {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,))}


def _make_batch(features, args, torch, device):
    from lerobot.utils.constants import ACTION

    g = torch.Generator().manual_seed(0)
    batch = {k: torch.rand(args.batch_size, *ft.shape, generator=g) for k, ft in features.items()}
    batch[ACTION] = torch.randn(args.batch_size, args.chunk_size, 7, generator=g)
    batch["action_is_pad"] = torch.zeros(args.batch_size, args.chunk_size, dtype=torch.bool)
    batch["index"] = torch.arange(args.batch_size)
    return {k: v.to(device) for k, v in batch.items()}


def build_case(name: str, args):
    """The policy, a training batch and an optimizer for one configuration."""
    import torch
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    import lerobot_lvtg  # noqa: F401
    from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
    from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy
    from lerobot_lvtg.policies.act_lvtg.steps_act_lvtg import raw_input_key

    torch.manual_seed(0)
    case = CASES[name]
    device = torch.device(args.device)
    common = {
        "device": args.device,
        "push_to_hub": False,
        "pretrained_backbone_weights": None,
        "dim_model": args.dim_model,
        "n_heads": 4,
        "dim_feedforward": 4 * args.dim_model,
        "n_encoder_layers": 2,
        "n_decoder_layers": 1,
        "n_vae_encoder_layers": 2,
        "chunk_size": args.chunk_size,
        "n_action_steps": args.chunk_size,
    }
    with_tactile = case.get("tactile_as_cameras") or case["policy"] == "act_lvtg"
    features, outputs = _features(args, bool(case.get("tactile_as_cameras")), with_tactile)
    if case["policy"] == "act":
        cfg = ACTConfig(**common)
        cls = ACTPolicy
    else:
        extra = {
            "tactile_mode": case["tactile_mode"],
            "tactile_cache_features": bool(case.get("cache")),
            "inference_channels_last": not case.get("default_layout"),
            "inference_native_convolutions": not case.get("onednn"),
            "inference_bfloat16_trunks": bool(case.get("bfloat16")),
            "tactile_use_visual_embedding": not case.get("no_visual_embedding"),
            "inference_int8_encoder": case.get("int8", "off"),
        }
        if case["tactile_mode"] == "pretrained":
            extra["tactile_encoder_path"] = str(_encoder(args))
        cfg = ACTLVTGConfig(**common, **extra)
        cls = ACTLVTGPolicy
    cfg.input_features, cfg.output_features = features, outputs
    policy = cls(cfg).to(device)
    if case.get("unfolded"):  # bypass `FrozenEncoderTokens.inference_encoder`'s folded copy
        branch = policy.model.tactile_branch
        branch.inference_encoder = lambda: branch.encoder
    batch = _make_batch(features, args, torch, device)
    if case.get("tactile_mode") == "pretrained":
        for key in ("observation.images.front", "observation.state"):
            batch[raw_input_key(key)] = batch[key]
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-5)
    return policy, batch, optimizer


def _timed(fn, device) -> float:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - t0


def train_step(policy, batch, optimizer) -> None:
    policy.train()
    loss, _ = policy.forward(batch)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


def select_action(policy, batch) -> None:
    import torch

    policy.eval()
    policy.reset()  # empty action queue: every call runs the model
    with torch.no_grad():
        policy.select_action({k: v[:1] for k, v in batch.items() if k.startswith("observation.")})


def select_action_gflop(policy, batch) -> float:
    """Floating-point operations of one `select_action` (PyTorch's FLOP counter: convolutions and matrix
    products, 2 per multiply-add), the compute floor that its latency is set against."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        select_action(policy, batch)
    return counter.get_total_flops() / 1e9


def action_change(policy, batch, switch) -> float:
    """Largest change of one `select_action` output (normalised action units, i.e. dataset standard
    deviations) between `switch(False)` and `switch(True)`, on the same weights and batch."""
    import torch

    outputs = []
    for enabled in (False, True):
        switch(enabled)
        policy.eval()
        policy.reset()
        with torch.no_grad():
            outputs.append(
                policy.select_action({k: v[:1] for k, v in batch.items() if k.startswith("observation.")})
            )
    return float((outputs[1] - outputs[0]).abs().max())


def bfloat16_action_change(policy, batch) -> float:
    """`action_change` of the policy's trunks in bfloat16 instead of float32."""
    return action_change(policy, batch, lambda on: setattr(policy.config, "inference_bfloat16_trunks", on))


def int8_action_change(policy, batch) -> float:
    """`action_change` of the frozen encoder's trunks in int8 instead of float32."""
    branch = policy.model.tactile_branch
    names = branch.int8_trunks
    return action_change(policy, batch, lambda on: setattr(branch, "int8_trunks", names if on else ()))


def record_activation_ranges(policy, batch) -> None:
    """One training-mode forward, which records the frozen trunks' activation ranges (`int8` cases: a
    policy never trained has none, and would run float32)."""
    import torch

    policy.train()
    with torch.no_grad():
        policy.forward(batch)


def gemm_gflop_per_s(device, size: int = 1024, rounds: int = 10) -> float:
    """What this machine's matrix product sustains (median of `rounds` square float32 products): the rate
    at which a network of convolutions and matrix products could at best run its FLOPs."""
    import torch

    a, b = torch.randn(size, size, device=device), torch.randn(size, size, device=device)
    times = [_timed(lambda: torch.mm(a, b), device) for _ in range(rounds + 1)][1:]
    return 2 * size**3 / statistics.median(times) / 1e9


def time_cases(args) -> dict:
    """Step time and select_action latency of every case, interleaved round-robin in one process so
    that load from other processes on a shared machine hits every case alike; medians over rounds."""
    import torch

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    built = {name: build_case(name, args) for name in CASES}
    steps = {name: [] for name in CASES}
    latency = {name: [] for name in CASES}
    for r in range(args.warmup + args.rounds):
        for name, (policy, batch, optimizer) in built.items():
            # Switching between training and inference changes the weight layout and rebuilds the folded
            # encoder: an untimed call in each mode first, so both are timed as a trainer or a deployed
            # policy runs them, in their steady state.
            train_step(policy, batch, optimizer)
            dt_step = _timed(lambda p=policy, b=batch, o=optimizer: train_step(p, b, o), device)
            select_action(policy, batch)
            dt_sel = _timed(lambda p=policy, b=batch: select_action(p, b), device)
            if r >= args.warmup:  # the cache case is then in its steady state (every frame seen)
                steps[name].append(dt_step)
                latency[name].append(dt_sel)
        print(f"  round {r + 1}/{args.warmup + args.rounds}", flush=True)
    gflop = {name: select_action_gflop(policy, batch) for name, (policy, batch, _) in built.items()}
    gemm = gemm_gflop_per_s(device)
    change = {
        name: bfloat16_action_change(policy, batch)
        for name, (policy, batch, _) in built.items()
        if CASES[name].get("bfloat16")
    }
    int8_change = {
        name: int8_action_change(policy, batch)
        for name, (policy, batch, _) in built.items()
        if CASES[name].get("int8")
    }
    median_latency = {name: statistics.median(latency[name]) for name in CASES}
    return {
        name: {
            "step_s_median": statistics.median(steps[name]),
            "step_s_min": min(steps[name]),
            "select_action_s_median": median_latency[name],
            "select_action_gflop": gflop[name],
            "select_action_gflop_per_s": gflop[name] / median_latency[name],
            "select_action_floor_s": gflop[name] / gemm,
            "trainable_params_m": sum(p.numel() for p in built[name][0].parameters() if p.requires_grad)
            / 1e6,
            **({"bfloat16_max_action_change": change[name]} if name in change else {}),
            **({"int8_max_action_change": int8_change[name]} if name in int8_change else {}),
        }
        for name in CASES
    }


def peak_memory(name: str, args) -> float:
    """Peak memory (MB) of one case over two training steps and a select_action, in this process."""
    import torch

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    policy, batch, optimizer = build_case(name, args)
    for _ in range(2):
        train_step(policy, batch, optimizer)
    select_action(policy, batch)
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated() / 2**20
    # VmHWM (peak resident set of this process image); getrusage's ru_maxrss would carry the parent's
    # peak over fork + exec.
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def control_loop_latency(name: str, args) -> dict:
    """`select_action` wall times (s) of one case called `args.loop_calls` times in a row, after
    `args.warmup + 2` untimed calls, in this process: median and 90th percentile."""
    import torch

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    policy, batch, _ = build_case(name, args)
    if CASES[name].get("int8"):
        record_activation_ranges(policy, batch)
    for _ in range(args.warmup + 2):
        select_action(policy, batch)
    times = sorted(_timed(lambda: select_action(policy, batch), device) for _ in range(args.loop_calls))
    return {
        "select_action_loop_s_median": statistics.median(times),
        "select_action_loop_s_p90": times[min(len(times) - 1, int(0.9 * len(times)))],
    }


def _child(args, **case) -> dict:
    """Run this script for one case in a fresh process (`--case` / `--loop_case`) and return its JSON."""
    cmd = [sys.executable, __file__, *(f"--{k}={v}" for k, v in case.items())]
    cmd += [
        f"--{k}={v}"
        for k, v in vars(args).items()
        if k not in ("case", "loop_case", "skip_memory", "skip_loop") and v is not None
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"case {case} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _encoder(args) -> Path:
    """A randomly initialised LVTG encoder for the bench's keys (timing does not depend on training)."""
    import torch

    from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
    from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder

    path = Path(args.tmp) / "encoder"
    if not (path / "model.safetensors").is_file():
        torch.manual_seed(0)
        LVTGEncoder(LVTGEncoderConfig(), load_backbone_weights=False).save_pretrained(path)
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--batch_size", type=int, default=8)
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--tactile_height", type=int, help="tactile image height (default: --height)")
    p.add_argument(
        "--tactile_width", type=int, help="tactile image width (default: --width); the sim's: 48x64"
    )
    p.add_argument("--dim_model", type=int, default=128)
    p.add_argument("--chunk_size", type=int, default=48)
    p.add_argument("--rounds", type=int, default=8, help="timed rounds (each runs every case once)")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--output", type=Path, default=RESULTS, help="results JSON (default results/policy.json)")
    p.add_argument("--skip_memory", action="store_true", help="skip the per-case peak-memory subprocesses")
    p.add_argument("--loop_calls", type=int, default=50, help="consecutive calls of each control-loop case")
    p.add_argument("--skip_loop", action="store_true", help="skip the per-mode control-loop subprocesses")
    p.add_argument("--case", help=argparse.SUPPRESS)
    p.add_argument("--loop_case", help=argparse.SUPPRESS)
    p.add_argument("--tmp", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.case:  # peak-memory child process
        print(json.dumps({"peak_memory_mb": peak_memory(args.case, args)}))
        return
    if args.loop_case:  # control-loop child process
        print(json.dumps(control_loop_latency(args.loop_case, args)))
        return

    with tempfile.TemporaryDirectory() as tmp:
        args.tmp = tmp
        _encoder(args)  # written once, before the children that load it
        memory = {}
        for name in CASES:  # before the timing run, while this process is small
            if args.skip_memory:
                memory[name] = {"peak_memory_mb": float("nan")}
                continue
            memory[name] = _child(args, case=name)
            print(f"  peak memory of {name}", flush=True)
        loop = {}
        for name in () if args.skip_loop else LOOP_CASES:  # one at a time, nothing else of ours running
            loop[name] = _child(args, loop_case=name)
            print(f"  control loop of {name}", flush=True)
        results = time_cases(args)
        for name in CASES:
            results[name].update(memory[name], **loop.get(name, {}))

    base = {stat: results["act (RGB only)"][f"step_s_{stat}"] for stat in ("median", "min")}
    same = {stat: results["act (RGB + tactile as cameras)"][f"step_s_{stat}"] for stat in ("median", "min")}
    print(
        f"\nact_lvtg vs LeRobot act, {args.device}, {args.threads} threads, batch {args.batch_size}, "
        f"{args.height}x{args.width} RGB + 2 tactile {args.tactile_height or args.height}x"
        f"{args.tactile_width or args.width}, dim_model {args.dim_model}, chunk {args.chunk_size}, "
        f"{args.rounds} interleaved rounds"
    )
    print(f"{'configuration':<32}{'step s':>8}{'x act':>7}{'x act+cams':>11}{'(min: x act':>12}{'x act+cams)':>12}"
          f"{'select_action s':>16}{'GFLOP':>7}{'GFLOP/s':>8}{'peak MB':>9}{'train. M':>9}")  # fmt: skip
    for name, r in results.items():
        for stat in ("median", "min"):
            r[f"step_vs_act_rgb_{stat}"] = r[f"step_s_{stat}"] / base[stat]
            r[f"step_vs_act_same_streams_{stat}"] = r[f"step_s_{stat}"] / same[stat]
        print(
            f"{name:<32}{r['step_s_median']:>8.3f}{r['step_vs_act_rgb_median']:>7.2f}"
            f"{r['step_vs_act_same_streams_median']:>11.2f}{r['step_vs_act_rgb_min']:>12.2f}"
            f"{r['step_vs_act_same_streams_min']:>12.2f}{r['select_action_s_median']:>16.4f}"
            f"{r['select_action_gflop']:>7.2f}{r['select_action_gflop_per_s']:>8.1f}"
            f"{r['peak_memory_mb']:>9.0f}{r['trainable_params_m']:>9.2f}"
        )
    pre, cached = results["act_lvtg pretrained"], results["act_lvtg pretrained + cache"]
    unfolded = results["act_lvtg pretrained, unfolded encoder"]
    same_latency = results["act (RGB + tactile as cameras)"]["select_action_s_median"]
    latency = {name: r["select_action_s_median"] for name, r in results.items()}
    print(
        f"select_action: pretrained {pre['select_action_s_median'] * 1e3:.1f} ms, unfolded encoder "
        f"{unfolded['select_action_s_median'] * 1e3:.1f} ms (x{unfolded['select_action_s_median'] / pre['select_action_s_median']:.2f}), "
        f"act with the same streams {same_latency * 1e3:.1f} ms"
    )
    for mode in ("none", "raw", "pretrained"):
        r = results[f"act_lvtg {mode}"]
        print(f"select_action {mode}: {r['select_action_gflop']:.2f} GFLOP in {r['select_action_s_median'] * 1e3:.1f} ms "
              f"({r['select_action_gflop_per_s']:.0f} GFLOP/s); at the matrix-product rate of this machine "
              f"{r['select_action_floor_s'] * 1e3:.1f} ms")  # fmt: skip
    for mode in ("raw", "pretrained"):
        ours = latency[f"act_lvtg {mode}"]  # channels-last, native convolutions: the defaults
        default = latency[f"act_lvtg {mode}, default layout"]
        onednn = latency[f"act_lvtg {mode}, oneDNN convolutions"]
        print(f"select_action {mode}: channels-last {ours * 1e3:.1f} ms, default layout {default * 1e3:.1f} ms "
              f"(x{default / ours:.2f})")  # fmt: skip
        print(f"select_action {mode}: native convolutions {ours * 1e3:.1f} ms, oneDNN {onednn * 1e3:.1f} ms "
              f"(x{onednn / ours:.2f})")  # fmt: skip
    if loop:
        print(f"select_action as a control loop ({args.loop_calls} consecutive calls, each case alone in "
              "its process): median / p90 ms")  # fmt: skip
        for name in LOOP_CASES:
            r = results[name]
            print(f"  {name:<40}{r['select_action_loop_s_median'] * 1e3:>7.1f}"
                  f"{r['select_action_loop_s_p90'] * 1e3:>7.1f}")  # fmt: skip
    for mode in ("none", "raw", "pretrained"):
        ours, bf16 = latency[f"act_lvtg {mode}"], latency[f"act_lvtg {mode}, bfloat16 trunks"]
        change = results[f"act_lvtg {mode}, bfloat16 trunks"]["bfloat16_max_action_change"]
        print(f"select_action {mode}: float32 {ours * 1e3:.1f} ms, bfloat16 trunks {bf16 * 1e3:.1f} ms "
              f"(x{ours / bf16:.2f} faster; actions move by at most {change:.4f} std)")  # fmt: skip
    for name in INT8_CASES:
        print(f"select_action {name}: {latency[name] * 1e3:.1f} ms against float32's "
              f"{latency['act_lvtg pretrained'] * 1e3:.1f} ms (x{latency['act_lvtg pretrained'] / latency[name]:.2f} "
              f"faster; actions move by at most {results[name]['int8_max_action_change']:.4f} std)")  # fmt: skip
    alone = latency["act_lvtg pretrained, no visual embedding"]
    print(f"select_action pretrained: with the visual embedding {latency['act_lvtg pretrained'] * 1e3:.1f} ms, "
          f"without (RGB encoded once) {alone * 1e3:.1f} ms")  # fmt: skip
    targets = {
        "pretrained <= 1.3x act with the same image streams (medians)": pre["step_vs_act_same_streams_median"]
        <= 1.3,
        "pretrained + cache <= 1.0x vision-only act (medians)": cached["step_vs_act_rgb_median"] <= 1.0,
        "select_action < 40 ms in every act_lvtg mode (medians)": all(
            v < 0.040
            for name, v in latency.items()
            if name.startswith("act_lvtg") and not any(b in name for b in (*BASELINE_CASES, *OPTION_CASES))
        ),
        "select_action < 40 ms in every act_lvtg mode with bfloat16 trunks (medians)": all(
            latency[f"act_lvtg {mode}, bfloat16 trunks"] < 0.040 for mode in ("none", "raw", "pretrained")
        ),
        "pretrained select_action < 40 ms with the int8 encoder, f_t / f_t and f_v (medians)": all(
            latency[name] < 0.040 for name in INT8_CASES
        ),
        "pretrained select_action <= 1.3x act with the same image streams (medians)": pre[
            "select_action_s_median"
        ]
        <= 1.3 * same_latency,
    }
    if loop:
        loop_latency = {name: results[name]["select_action_loop_s_median"] for name in LOOP_CASES}
        targets["select_action < 40 ms in every act_lvtg mode as a control loop (medians)"] = all(
            loop_latency[f"act_lvtg {mode}"] < 0.040 for mode in ("none", "raw", "pretrained")
        )
        targets["select_action < 40 ms in every act_lvtg mode with bfloat16 trunks as a control loop"] = all(
            loop_latency[f"act_lvtg {mode}, bfloat16 trunks"] < 0.040
            for mode in ("none", "raw", "pretrained")
        )
        targets["pretrained select_action <= 1.3x act with the same image streams as a control loop"] = (
            loop_latency["act_lvtg pretrained"] <= 1.3 * loop_latency["act (RGB + tactile as cameras)"]
        )
        targets["pretrained select_action < 40 ms without the visual embedding as a control loop"] = (
            loop_latency["act_lvtg pretrained, no visual embedding"] < 0.040
        )
        targets["pretrained select_action < 40 ms with the int8 encoder as a control loop"] = all(
            loop_latency[name] < 0.040 for name in INT8_CASES
        )
    for target, ok in targets.items():
        print(f"target {target}: {'met' if ok else 'NOT met'}")
    from lerobot_lvtg.policies.act_lvtg.bfloat16_trunks import bfloat16_supported

    skipped = ("case", "loop_case", "tmp", "skip_memory", "skip_loop", "output")
    settings = {k: v for k, v in vars(args).items() if k not in skipped}
    settings["cpu_bfloat16"] = bfloat16_supported()
    payload = {"settings": settings, "results": results,
               "targets": targets}  # fmt: skip
    from lerobot_lvtg.utils.io import write_json_atomic

    write_json_atomic(args.output, payload)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()

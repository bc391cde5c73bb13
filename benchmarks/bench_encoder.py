"""Training throughput of the LVTG encoder on CPU vs the FLOP bound of its two ResNet-18 passes.

For 224x224 and 640x480 inputs (the paper's resolution) and both tactile fingers, one training step is
forward + backward + AdamW on a batch, with f_v run on the RGB frames ("no cache") or replaced by cached f_v
features ("cached", `--cache_visual_features=true`). The FLOP bound is measured, in this run, as the
machine's fp32 matmul throughput divided by the FLOPs of one training sample, counted by
`torch.utils.flop_counter.FlopCounterMode` on the same step (f_v forward; f_t forward + backward per finger).
Data loading is not included (the step consumes in-memory tensors).

Usage:
    python benchmarks/bench_encoder.py [--threads 2] [--batch 2]
"""

import argparse
import statistics
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.modeling_lvtg_encoder import VISUAL_FEATURES_KEY, LVTGEncoder
from lerobot_lvtg.utils.io import write_json_atomic

KEYS = ("observation.images.front", "observation.images.tactile_left", "observation.images.tactile_right")


def matmul_gflops(n: int = 1024, repeats: int = 10) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * n**3 / statistics.median(times) / 1e9


def make_batch(batch: int, h: int, w: int, cached: bool, model: LVTGEncoder) -> dict:
    out = {k: torch.rand(batch, 3, h, w) for k in KEYS}
    out["observation.state"] = torch.randn(batch, 7)
    if cached:
        out[VISUAL_FEATURES_KEY] = model.visual_features(out.pop(KEYS[0]))
    return out


def train_step(model: LVTGEncoder, opt: torch.optim.Optimizer, batch: dict) -> None:
    loss, _ = model(batch)
    opt.zero_grad()
    loss.backward()
    opt.step()


def bench_pair(h: int, w: int, batch: int, steps: int) -> list[dict]:
    """Uncached and cached steps at one resolution, interleaved (A, B, A, B, ...) so that the load of the
    shared machine hits both alike; returns one row per variant."""
    variants = []
    for cached in (False, True):
        torch.manual_seed(0)
        model = LVTGEncoder(LVTGEncoderConfig()).train()
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
        data = make_batch(batch, h, w, cached, model)
        with FlopCounterMode(display=False) as counter:
            loss, _ = model(data)
            loss.backward()
        train_step(model, opt, data)  # warm-up
        variants.append(
            {"model": model, "opt": opt, "data": data, "flops": counter.get_total_flops(), "times": []}
        )
    for _ in range(steps):
        for v in variants:
            t0 = time.perf_counter()
            train_step(v["model"], v["opt"], v["data"])
            v["times"].append(time.perf_counter() - t0)
    return [
        {
            "resolution": f"{w}x{h}",
            "cached_visual_features": cached,
            "samples_per_s": batch / statistics.median(v["times"]),
            "gflop_per_sample": v["flops"] / batch / 1e9,
        }
        for cached, v in zip((False, True), variants, strict=True)
    ]


def bench_pipeline(steps: int, batch: int) -> list[dict]:
    """End-to-end `pretrain` steps (data loading, video decoding, enhancement, update) on the synthetic
    64x64 dataset, with and without cached f_v features; median of the steps after the first."""
    import tempfile

    from lerobot.configs.default import DatasetConfig

    from lerobot_lvtg.datasets.synthetic import build_synthetic_dataset
    from lerobot_lvtg.encoder.data import AugmentationConfig
    from lerobot_lvtg.encoder.evaluation import RetrievalEvalConfig
    from lerobot_lvtg.encoder.training import LVTGPretrainConfig, pretrain

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ds = build_synthetic_dataset(Path(tmp) / "ds")
        for cached in (False, True):
            cfg = LVTGPretrainConfig(
                dataset=DatasetConfig(repo_id=ds.repo_id, root=str(ds.root), video_backend="pyav"),
                output_dir=Path(tmp) / f"run{int(cached)}",
                steps=steps,
                batch_size=batch,
                num_workers=0,
                save_freq=0,
                augmentation=AugmentationConfig(visual=False),
                cache_visual_features=cached,
                eval=RetrievalEvalConfig(enable=False),
                progress_bar=False,
            )
            t0 = time.perf_counter()
            result = pretrain(cfg)
            total = time.perf_counter() - t0
            times = [result.step_seconds[s] for s in sorted(result.step_seconds)[1:]]
            rows.append(
                {
                    "resolution": "64x64 (dataset)",
                    "cached_visual_features": cached,
                    "samples_per_s": batch / statistics.median(times),
                    "run_seconds_incl_setup": total,
                }
            )
    rows[1]["speedup_vs_uncached"] = rows[1]["samples_per_s"] / rows[0]["samples_per_s"]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--steps", type=int, default=2, help="timed steps per setting (after one warm-up)")
    parser.add_argument("--pipeline", action="store_true", help="also time end-to-end lvtg-pretrain steps")
    parser.add_argument("--pipeline_steps", type=int, default=8)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "encoder.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    peak_before = matmul_gflops()
    rows = []
    for h, w, steps in ((224, 224, args.steps + 1), (480, 640, args.steps)):
        rows += bench_pair(h, w, args.batch, steps)
    peak = max(peak_before, matmul_gflops())  # the machine is shared: take the better of two measurements
    for r in rows:
        r["flop_bound_samples_per_s"] = peak / r["gflop_per_sample"]
        r["fraction_of_bound"] = r["samples_per_s"] / r["flop_bound_samples_per_s"]
    for h_w in ("224x224", "640x480"):
        base, fast = (r for r in rows if r["resolution"] == h_w)
        fast["speedup_vs_uncached"] = fast["samples_per_s"] / base["samples_per_s"]

    print(
        f"matmul fp32: {peak:.1f} GFLOP/s on {args.threads} thread(s); batch {args.batch}; 2 tactile fingers"
    )
    print(
        f"{'resolution':<11}{'f_v cache':<10}{'GFLOP/sample':>13}{'samples/s':>11}{'bound':>9}{'of bound':>10}{'speed-up':>10}"
    )
    for r in rows:
        speedup = f"{r['speedup_vs_uncached']:.2f}x" if "speedup_vs_uncached" in r else "-"
        print(
            f"{r['resolution']:<11}{'yes' if r['cached_visual_features'] else 'no':<10}{r['gflop_per_sample']:>13.1f}"
            f"{r['samples_per_s']:>11.3f}{r['flop_bound_samples_per_s']:>9.3f}{r['fraction_of_bound']:>10.0%}{speedup:>10}"
        )
    result = {"matmul_gflops": peak, "threads": args.threads, "batch_size": args.batch, "rows": rows}
    if args.pipeline:
        pipe = bench_pipeline(args.pipeline_steps, 16)
        print(
            "end-to-end lvtg-pretrain steps, synthetic 64x64 dataset, batch 16 (data + enhancement + update):"
        )
        for r in pipe:
            speedup = f"{r['speedup_vs_uncached']:.2f}x" if "speedup_vs_uncached" in r else "-"
            print(
                f"  f_v cache {'yes' if r['cached_visual_features'] else 'no ':<4} {r['samples_per_s']:8.2f} samples/s  {speedup}"
            )
        result["pipeline"] = pipe
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

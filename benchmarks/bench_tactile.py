"""Tactile pipeline throughput: fused remap + enhancement vs the straightforward pipeline vs a bare remap.

All on one thread (`cv2.setNumThreads(1)`, `torch.set_num_threads(1)`), 640x480 raw frames from a
fisheye camera, a 400x150 gel patch (80 x 30 mm at 5 px/mm):

* fused: `TactileRectifier` (one fixed-point remap, undistortion and ROI composed) + `TactileEnhancer`;
* straightforward: the paper's stages one after the other, each done sensibly: a full-frame fisheye
  undistortion with a precomputed remap table, then `cv2.warpAffine` of the ROI, then the float64
  enhancement `enhance()` as written in the paper;
* bare remap: one `cv2.remap` of the patch size with the same maps, the floor for any remap pipeline;
* torch: the `lvtg_tactile_enhance` processor step on batches of float (B, 3, H, W), enhance-only and
  with rectification.

Timings are medians over rounds, in the same run (the machine is shared), and ratios are reported.

    python benchmarks/bench_tactile.py            # ~30 s
    python benchmarks/bench_tactile.py --rounds 3 # quicker
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from lerobot_lvtg.tactile.calibration import TactileCalibration
from lerobot_lvtg.tactile.enhance import TactileEnhancer, enhance
from lerobot_lvtg.tactile.processor_tactile import TactileEnhanceStep
from lerobot_lvtg.tactile.rectify import TactileRectifier, roi_transform
from lerobot_lvtg.utils.io import write_json_atomic

RESULTS = Path(__file__).parent / "results" / "tactile.json"
RAW_SIZE = (640, 480)
ROI_SIZE = (400, 150)


def make_calibration(reference: np.ndarray | None = None) -> TactileCalibration:
    return TactileCalibration(
        camera_matrix=[[262.0, 0.0, 321.5], [0.0, 263.0, 238.7], [0.0, 0.0, 1.0]],
        dist_coeffs=[0.06, -0.02, 0.008, -0.002],
        image_size=RAW_SIZE,
        roi_corners=[[118.0, 168.0], [522.0, 179.0], [518.0, 331.0], [114.0, 320.0]],
        roi_size=ROI_SIZE,
        alpha=0.8,
        reference=reference,
    )


def make_frames(n: int, seed: int = 0) -> list[np.ndarray]:
    """Gel-like raw frames: smooth shading, an LED gradient, noise and a moving press."""
    rng = np.random.default_rng(seed)
    w, h = RAW_SIZE
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    base = 60 * np.exp(0.8 * y / h) * (1 + 0.1 * np.sin(0.05 * x) * np.cos(0.07 * y))
    frames = []
    for i in range(n):
        press = 30 * np.exp(-((x - 200 - 30 * i) ** 2 + (y - 240) ** 2) / 800)
        grey = base - press + rng.normal(0, 2, (h, w))
        frames.append(np.clip(np.repeat(grey[..., None], 3, axis=2), 0, 255).astype(np.uint8))
    return frames


def _run_for(fn, inputs: list, min_seconds: float) -> float:
    """Mean seconds per call over a stretch of at least `min_seconds`."""
    count, start = 0, time.perf_counter()
    while True:
        fn(inputs[count % len(inputs)])
        count += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return elapsed / count


def time_cases(cases: dict, rounds: int, min_seconds: float) -> dict[str, list[float]]:
    """Seconds per call of every case, per round; the cases take turns within each round, so that
    all of them see the same load on a shared machine (ratios are then taken round by round)."""
    for fn, inputs in cases.values():
        for item in inputs[:3]:
            fn(item)  # warm up
    per_round: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(rounds):
        for name, (fn, inputs) in cases.items():
            per_round[name].append(_run_for(fn, inputs, min_seconds))
    return per_round


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--min-seconds", type=float, default=0.4, help="per round and case")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    frames = make_frames(8)
    calibration = make_calibration()
    rectifier = TactileRectifier(calibration)
    reference = rectifier(make_frames(1, seed=1)[0])
    calibration = make_calibration(reference)
    rectifier = TactileRectifier(calibration)
    enhancer = TactileEnhancer(reference, calibration.alpha, calibration.gain)

    # Straightforward pipeline: precomputed full-frame undistortion, then the ROI affine warp, then float64.
    k, d = calibration.camera_matrix, calibration.dist_coeffs.reshape(4, 1)
    und1, und2 = cv2.fisheye.initUndistortRectifyMap(k, d, np.eye(3), k, RAW_SIZE, cv2.CV_16SC2)
    affine = roi_transform(calibration)[0][:2]

    def straightforward(raw):
        undistorted = cv2.remap(raw, und1, und2, cv2.INTER_LINEAR)
        roi = cv2.warpAffine(undistorted, affine, ROI_SIZE, flags=cv2.INTER_LINEAR)
        return enhance(roi, reference, calibration.alpha, calibration.gain)

    def fused(raw):
        return enhancer(rectifier(raw))

    fixed_xy, fixed_frac = rectifier._fixed_xy, rectifier._fixed_frac

    def bare_remap(raw):
        return cv2.remap(raw, fixed_xy, fixed_frac, cv2.INTER_LINEAR)

    rectified = [rectifier(f) for f in frames]
    cases = {
        "fused": (fused, frames),
        "straightforward": (straightforward, frames),
        "bare_remap": (bare_remap, frames),
        "rectify_only": (rectifier, frames),
        "enhance_only": (enhancer, rectified),
    }
    per_round = time_cases(cases, args.rounds, args.min_seconds)
    seconds = {name: float(np.median(values)) for name, values in per_round.items()}

    def paired(numerator: str, denominator: str) -> float:
        return float(np.median(np.array(per_round[numerator]) / np.array(per_round[denominator])))

    # Agreement of the two pipelines (different interpolation: one resampling vs two).
    agreement = float(
        np.mean([np.abs(fused(f).astype(int) - straightforward(f).astype(int)).mean() for f in frames])
    )

    # Torch processor step, batched.
    key = "observation.images.tactile_left"
    torch_cases, batches = {}, {}
    for rectify in (False, True):
        step = TactileEnhanceStep.from_calibrations({key: calibration}, rectify=rectify)
        source = frames if rectify else rectified
        for batch in (1, 8, 32):
            stack = np.stack([source[i % len(source)] for i in range(batch)])
            tensor = torch.from_numpy(stack).permute(0, 3, 1, 2).float() / 255
            name = f"{'rectify+enhance' if rectify else 'enhance'}_b{batch}"
            torch_cases[name] = (lambda t, step=step: step.enhance_tensor(key, t), [tensor])
            batches[name] = batch
    with torch.inference_mode():
        torch_rounds = time_cases(torch_cases, max(3, args.rounds // 2), args.min_seconds)
    torch_results = {name: batches[name] / float(np.median(v)) for name, v in torch_rounds.items()}

    fps = {name: 1.0 / s for name, s in seconds.items()}
    results = {
        "machine": f"{platform.processor() or platform.machine()}, 1 thread (cv2 and torch), shared CPU",
        "raw_size": list(RAW_SIZE),
        "roi_size": list(ROI_SIZE),
        "fps": fps,
        "ms_per_frame": {name: 1e3 * s for name, s in seconds.items()},
        "ratios": {  # medians of the per-round ratios
            "fused_over_straightforward_speedup": paired("straightforward", "fused"),
            "fused_time_over_bare_remap": paired("fused", "bare_remap"),
        },
        "targets": {
            "fused_at_least_3x_straightforward": paired("straightforward", "fused") >= 3,
            "fused_within_2x_bare_remap": paired("fused", "bare_remap") <= 2,
            "fused_at_least_500_fps": fps["fused"] >= 500,
        },
        "fused_vs_straightforward_mean_abs_diff_grey": agreement,
        "torch_step_frames_per_s": torch_results,
        "rounds": args.rounds,
        "load_average_1min_at_end": os.getloadavg()[0],
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.output, results)

    print(
        f"tactile pipeline, {RAW_SIZE[0]}x{RAW_SIZE[1]} -> {ROI_SIZE[0]}x{ROI_SIZE[1]}, one thread "
        f"(load average {results['load_average_1min_at_end']:.1f})"
    )
    print(f"{'case':<18}{'frames/s':>12}{'ms/frame':>10}")
    for name in cases:
        print(f"{name:<18}{fps[name]:>12.0f}{1e3 * seconds[name]:>10.3f}")
    print(
        f"fused speed-up over straightforward: {results['ratios']['fused_over_straightforward_speedup']:.2f}x"
    )
    print(f"fused time / bare remap time:         {results['ratios']['fused_time_over_bare_remap']:.2f}x")
    print(f"mean |fused - straightforward|:       {agreement:.3f} grey levels")
    print("torch step (frames/s):", ", ".join(f"{k} {v:.0f}" for k, v in torch_results.items()))
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()

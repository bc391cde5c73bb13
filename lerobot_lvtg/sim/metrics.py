"""The paper's per-task metrics from episode results, with Wilson 95 % intervals on the completion rate."""

import math

import numpy as np


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a success rate (95 % by default): honest at small n and at 0 or 1."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # At 0 or n successes the bound on that side is exactly 0 or 1, which rounding can miss by 1e-16.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def episode_metrics(results) -> dict:
    """The paper's metrics from per-episode results (`EpisodeResult`s)."""
    n = len(results)
    successes = [r for r in results if r.success]
    rate = len(successes) / n if n else 0.0
    duration = float(np.mean([r.duration_s for r in successes])) if successes else math.nan
    return {
        "episodes": n,
        "completion_rate": rate,
        "completion_ci95": list(wilson_interval(len(successes), n)),
        "duration_s": duration,
        "slip_count": int(sum(r.slip_count for r in results)),
        "slips_per_episode": float(np.mean([r.slip_count for r in results])) if n else 0.0,
        "damage_count": int(sum(r.damage_count for r in results)),
        "efficiency": rate / duration if successes else 0.0,
        "failures": {
            k: sum(r.failure == k for r in results) for k in sorted({r.failure for r in results} - {""})
        },
    }


def format_metrics(name: str, m: dict) -> str:
    head = f"{'controller':<22} {'episodes':>8} {'completion':>10} {'95% CI':>12} {'duration_s':>10} {'slips':>6} {'damage':>6} {'efficiency':>10}"
    dur = "-" if math.isnan(m["duration_s"]) else f"{m['duration_s']:.2f}"
    lo, hi = m["completion_ci95"]
    row = (f"{name:<22} {m['episodes']:>8} {m['completion_rate']:>10.2f} {f'[{lo:.2f}, {hi:.2f}]':>12} {dur:>10} "
           f"{m['slip_count']:>6} {m['damage_count']:>6} {m['efficiency']:>10.3f}")  # fmt: skip
    return head + "\n" + row

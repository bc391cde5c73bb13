"""Noise on the commands a scripted demonstrator executes, for demonstrations that show recoveries."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from lerobot_lvtg.sim.constants import STATE_NAMES


@dataclass(frozen=True)
class ActionNoise:
    """Noise added to the commands a scripted demonstrator *executes*, never to the ones it records.

    Demonstrations of a perfect script only visit the states the script itself reaches, so a policy
    imitating it has never seen how to recover from its own small errors, and those compound (a hand
    that drifts while it lifts, a grip that creeps open). Executing perturbed commands while recording
    the script's own command in each perturbed state (the noise-injection idea of DART, Laskey et al.
    2017) puts those recoveries in the data: the recorded target points back to where the script wants
    to be, not to where the hand already is.

    The noise of each action dimension is an AR(1) process, n_t = rho n_{t-1} + sqrt(1 - rho^2) std e_t,
    with stationary standard deviation `std` (m): correlated noise drifts like a policy's errors do.

    Args:
        std: Per-dimension standard deviation (m), keyed by `STATE_NAMES` (dimensions left out get none).
        correlation: rho in [0, 1): 0 is white noise; 0.8 decorrelates over about 5 control steps.
    """

    std: dict[str, float] = field(default_factory=dict)
    correlation: float = 0.8

    def __post_init__(self):
        unknown = sorted(set(self.std) - set(STATE_NAMES))
        if unknown:
            raise ValueError(f"`action_noise_std` keys must be among {STATE_NAMES}; got {unknown}")
        negative = {k: v for k, v in self.std.items() if not v >= 0}
        if negative:
            raise ValueError(f"`action_noise_std` values must be >= 0 m; got {negative}")
        if not 0 <= self.correlation < 1:
            raise ValueError(f"`action_noise_correlation` must be in [0, 1); got {self.correlation}")

    @property
    def scale(self) -> np.ndarray:
        """Standard deviation per action dimension, in `STATE_NAMES` order."""
        return np.array([self.std.get(name, 0.0) for name in STATE_NAMES])

    def samples(self, seed: int) -> Iterator[np.ndarray]:
        """The episode's noise, one (4,) vector per control step: reproducible from the episode seed."""
        rng = np.random.default_rng([seed, 13])
        rho, scale = self.correlation, self.scale
        # Started from the stationary distribution, so the first step is as noisy as the rest.
        current = rng.normal(size=scale.shape) * scale
        while True:
            yield current
            current = rho * current + np.sqrt(1 - rho**2) * rng.normal(size=scale.shape) * scale

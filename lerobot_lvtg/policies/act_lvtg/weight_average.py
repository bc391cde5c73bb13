"""An exponential moving average of a policy's trainable weights, kept beside them.

Behaviour cloning's closed-loop success swings widely between neighbouring checkpoints of one run, while
the training loss barely moves: each SGD step shifts the policy's action in states the demonstrations do
not cover. An exponential moving average of the weights over the last few hundred steps smooths that
noise out (the warm-up schedule `1 - (1 + n)^(-power)` is the one diffusion-policy trainers use).

The average lives in buffers, so it travels in `model.safetensors` and through `--resume` with everything
else; the owner swaps it into the live parameters while it is in eval mode (`apply` / `restore`).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class WeightAverage(nn.Module):
    """Shadow copies of `parameters`, updated by `update()` after each optimiser step.

    Args:
        parameters: The named parameters to average (the trainable ones; frozen weights need none).
        max_decay: Ceiling of the per-step decay, in (0, 1) (`ACTLVTGConfig` checks `ema_decay`): the
            average spans about 1 / (1 - decay) steps.
        power: Warm-up exponent: the decay at update n is min(max_decay, 1 - (1 + n)^(-power)), so the
            first updates follow the weights closely and the window widens as training settles.
    """

    def __init__(self, parameters: dict[str, nn.Parameter], max_decay: float, power: float = 0.75):
        super().__init__()
        self.max_decay = max_decay
        self.power = power
        self._live = list(parameters.values())
        # Buffer names cannot hold dots; the parameter's own path keeps the file readable.
        self._names = [name.replace(".", "__") for name in parameters]
        for name, param in zip(self._names, self._live, strict=True):
            self.register_buffer(name, param.detach().clone())
        self.register_buffer("num_updates", torch.zeros((), dtype=torch.long))
        self.applied = False

    def _shadows(self) -> list[Tensor]:
        return [getattr(self, name) for name in self._names]

    def decay(self) -> float:
        """The decay of the next update."""
        n = int(self.num_updates)
        return min(self.max_decay, 1.0 - (1.0 + n) ** -self.power)

    @torch.no_grad()
    def update(self) -> None:
        """Move the average toward the live weights: shadow += (1 - decay) (live - shadow)."""
        if self.applied:
            raise RuntimeError("The weight average is swapped into the model; restore it before updating.")
        weight = 1.0 - self.decay()
        torch._foreach_lerp_(self._shadows(), [p.detach() for p in self._live], weight)
        self.num_updates += 1

    @torch.no_grad()
    def _swap(self) -> None:
        for live, shadow in zip(self._live, self._shadows(), strict=True):
            held = live.detach().clone()
            live.copy_(shadow)
            shadow.copy_(held)

    def apply(self) -> None:
        """Put the averaged weights into the live parameters (the trained ones wait in the buffers)."""
        if not self.applied:
            self._swap()
            self.applied = True

    def restore(self) -> None:
        """Put the trained weights back into the live parameters."""
        if self.applied:
            self._swap()
            self.applied = False

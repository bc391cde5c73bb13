"""An exponential moving average of a policy's trainable weights and batch-norm statistics.

Behaviour cloning's closed-loop success swings widely between neighbouring checkpoints of one run, while
the training loss barely moves: each SGD step shifts the policy's action in states the demonstrations do
not cover. An exponential moving average of the weights over the last few hundred steps smooths that
noise out (the warm-up schedule `1 - (1 + n)^(-power)` is the one diffusion-policy trainers use).

The average lives in buffers, so it travels in `model.safetensors` and through `--resume` with everything
else; the owner swaps it into the live parameters while it is in eval mode (`apply` / `restore`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn


class WeightAverage(nn.Module):
    """Shadow copies of `tensors`, updated by `update()` after each optimiser step.

    Args:
        tensors: Returns the named tensors to average, always the same names in the same order: the
            trainable parameters (frozen weights need none) and the buffers that follow them, such as
            batch norms' running statistics. Called at every use, because `Module.to` replaces buffers
            (parameters keep their identity), so a tensor held from construction could go stale.
        max_decay: Ceiling of the per-step decay, in (0, 1) (`ACTLVTGConfig` checks `ema_decay`): the
            average spans about 1 / (1 - decay) steps.
        power: Warm-up exponent: the decay at update n is min(max_decay, 1 - (1 + n)^(-power)), so the
            first updates follow the weights closely and the window widens as training settles.
    """

    def __init__(self, tensors: Callable[[], dict[str, Tensor]], max_decay: float, power: float = 0.75):
        super().__init__()
        self.max_decay = max_decay
        self.power = power
        self._tensors = tensors
        live = tensors()
        # Buffer names cannot hold dots; the tensor's own path keeps the file readable.
        self._names = [name.replace(".", "__") for name in live]
        for name, tensor in zip(self._names, live.values(), strict=True):
            self.register_buffer(name, tensor.detach().clone())
        self.register_buffer("num_updates", torch.zeros((), dtype=torch.long))
        self.applied = False

    def _live(self) -> list[Tensor]:
        return [t.detach() for t in self._tensors().values()]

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
        torch._foreach_lerp_(self._shadows(), self._live(), weight)
        self.num_updates += 1

    @torch.no_grad()
    def _swap(self) -> None:
        for live, shadow in zip(self._live(), self._shadows(), strict=True):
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

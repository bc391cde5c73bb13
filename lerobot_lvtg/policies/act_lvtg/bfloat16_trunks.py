"""Convolutional trunks in bfloat16 while an eval-mode policy predicts on CPU (`inference_bfloat16_trunks`).

On a CPU with bfloat16 dot-product instructions (AVX512-BF16, AMX), oneDNN runs a ResNet-18 trunk at batch
1 with bfloat16 weights faster than PyTorch's float32 kernels (`benchmarks/bench_policy.py` measures what
that leaves of a whole `select_action`: x1.02-1.24 on 2 cores at the sim's sizes). Only the trunks switch: each
runs as an inference copy with its batch norms folded and its weights in bfloat16, its inputs cast to
bfloat16 and its outputs back to float32, so pooling, projections, the transformer and the action head
keep computing in float32. The trunks' own weights and the checkpoint stay float32.

A trunk is switched by giving it a subclass of its own class whose `forward` (and `feature_map`, where the
class has one) run the copy while `bfloat16_trunks()` is active; its parameters and state-dict keys are
unchanged, and outside that context it computes exactly as before.
"""

from __future__ import annotations

import contextlib
import contextvars
import copy
import functools
from collections.abc import Callable, Iterator

import torch
from torch import Tensor, nn
from torch.utils._pytree import tree_map_only

from lerobot_lvtg.encoder.modeling_lvtg_encoder import fold_batch_norms_

_ACTIVE: contextvars.ContextVar[bool] = contextvars.ContextVar("act_lvtg_bfloat16_trunks", default=False)
_TRUNK_METHODS = ("forward", "feature_map")


def bfloat16_supported() -> bool:
    """Whether this CPU has native bfloat16 dot products (elsewhere bfloat16 arithmetic is emulated, slowly)."""
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in checks)


@contextlib.contextmanager
def bfloat16_trunks(enabled: bool = True) -> Iterator[None]:
    """While active, the trunks given to `run_in_bfloat16` compute in bfloat16."""
    token = _ACTIVE.set(enabled)
    try:
        yield
    finally:
        _ACTIVE.reset(token)


@contextlib.contextmanager
def onednn_enabled(enabled: bool) -> Iterator[None]:
    """oneDNN's convolutions on or off for the block, restored afterwards. Only the on/off switch: the other
    oneDNN flags are left as they are (`torch.backends.mkldnn.flags` would reset them to its defaults)."""
    previous = torch.backends.mkldnn.set_flags(enabled, None, None, None)[0]
    try:
        yield
    finally:
        torch.backends.mkldnn.set_flags(previous, None, None, None)


def _to_bfloat16(t: Tensor) -> Tensor:
    if not t.is_floating_point():
        return t
    return t.to(torch.bfloat16, memory_format=torch.channels_last if t.ndim == 4 else torch.preserve_format)


def _bfloat16_copy(trunk: nn.Module, base: type[nn.Module]) -> nn.Module:
    """`trunk`'s inference copy: batch norms folded, bfloat16 weights, channels-last, of class `base`;
    kept outside the module tree (not in the state dict) and rebuilt once the weights change."""
    params = list(trunk.parameters())
    # In-place updates (an optimiser step, a state-dict load) bump the version counters; a copied or moved
    # module has new storage. A trunk built under `torch.inference_mode` (the frozen encoder's folded copy,
    # made on the first call of `lerobot-eval`) holds inference tensors, which have no version counter and
    # cannot be updated in place outside that mode: the folded copy is rebuilt instead when its source
    # changes.
    versions = sum(0 if p.is_inference() else p._version for p in params)
    key = (params[0].data_ptr(), params[0].device, versions)
    cached = trunk.__dict__.get("_bfloat16_inference_copy")
    if cached is not None and cached[1] == key:
        return cached[0]
    trunk.__dict__.pop("_bfloat16_inference_copy", None)
    fast = copy.deepcopy(trunk)
    fast.__class__ = base
    fast = fold_batch_norms_(fast).to(torch.bfloat16).to(memory_format=torch.channels_last)
    trunk.__dict__["_bfloat16_inference_copy"] = (fast, key)
    return fast


def _switchable(method: Callable, base: type[nn.Module]) -> Callable:
    @functools.wraps(method)
    def run(self, *args, **kwargs):
        if not _ACTIVE.get():
            return method(self, *args, **kwargs)
        fast = _bfloat16_copy(self, base)
        # bfloat16 convolutions are oneDNN's (PyTorch's native CPU kernels are several times slower in
        # bfloat16): oneDNN is on for the call even where `inference_native_convolutions` turned it off.
        with onednn_enabled(True):
            out = method(fast, *tree_map_only(Tensor, _to_bfloat16, args), **kwargs)
        return tree_map_only(Tensor, lambda t: t.float() if t.is_floating_point() else t, out)

    return run


@functools.cache
def _bfloat16_class(cls: type[nn.Module]) -> type[nn.Module]:
    methods = {name: _switchable(getattr(cls, name), cls) for name in _TRUNK_METHODS if hasattr(cls, name)}
    return type(
        f"Bfloat16{cls.__name__}", (cls,), {**methods, "_bfloat16_trunk": True, "__module__": __name__}
    )


def run_in_bfloat16(trunk: nn.Module) -> nn.Module:
    """Make `trunk` compute in bfloat16 inside `bfloat16_trunks()` (in place; returns it)."""
    if not getattr(type(trunk), "_bfloat16_trunk", False):
        trunk.__class__ = _bfloat16_class(type(trunk))
    return trunk

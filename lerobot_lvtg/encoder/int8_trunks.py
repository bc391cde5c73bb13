"""int8 copies of the encoder's frozen ResNet trunks for CPU inference, and the activation ranges they need.

Static post-training quantisation with PyTorch's FX graph mode: weights int8 per output channel,
activations uint8 per tensor, each activation's range recorded beforehand from real inputs
(`ActivationRanges`). At batch 1 a float32 ResNet-18 trunk reads its 45 MB of weights from memory at every
call; the int8 copy reads a quarter of that through fbgemm's (or oneDNN's) int8 kernels. Not the same
function: every activation is rounded to 256 levels of its recorded range (128 on x86 CPUs without VNNI).

The FX API is the one in `torch.ao.quantization`, which PyTorch has deprecated in favour of torchao's
export-based flow; that flow runs its quantised graphs fast only through `torch.compile`, which needs a C++
toolchain at run time. The FX flow runs PyTorch's own quantised CPU kernels eagerly.
"""

from __future__ import annotations

import copy
import warnings

import torch
from torch import Tensor, nn
from torch.ao.quantization import MinMaxObserver, PerChannelMinMaxObserver, QConfig, QConfigMapping
from torch.ao.quantization.observer import ObserverBase
from torch.nn import functional as F

from lerobot_lvtg.encoder.modeling_lvtg_encoder import ResNetTrunk, fold_batch_norms_

# x86 int8 kernels without VNNI instructions sum pairs of u8 x s8 products in 16 bits, which saturates
# unless activations use 7 bits (PyTorch's default qconfig for these engines does the same); with VNNI
# (AVX512-VNNI, AVX-VNNI) the sums are 32-bit and activations keep all 8 bits.
_X86_ENGINES = ("x86", "fbgemm", "onednn")


def int8_supported() -> bool:
    """Whether this PyTorch build has a quantised CPU engine."""
    return torch.backends.quantized.engine != "none"


def _reduce_range() -> bool:
    vnni = getattr(torch.cpu, "_is_vnni_supported", lambda: False)()
    return torch.backends.quantized.engine in _X86_ENGINES and not vnni


def _qconfig_mapping() -> QConfigMapping:
    activation = MinMaxObserver.with_args(
        dtype=torch.quint8, qscheme=torch.per_tensor_affine, reduce_range=_reduce_range()
    )
    weight = PerChannelMinMaxObserver.with_args(dtype=torch.qint8, qscheme=torch.per_channel_symmetric)
    return QConfigMapping().set_global(QConfig(activation=activation, weight=weight))


class _FeatureMap(nn.Module):
    """A trunk's layer-4 feature map as `forward`, the method FX traces."""

    def __init__(self, trunk: ResNetTrunk):
        super().__init__()
        self.trunk = trunk

    def forward(self, x: Tensor) -> Tensor:
        return self.trunk.feature_map(x)


def _observed_graph(trunk: ResNetTrunk) -> torch.fx.GraphModule:
    """The trunk, batch norms folded, traced by FX with an observer on every activation to quantise.

    The folded batch norms are `nn.Identity` modules; they are cut out of the graph first so that each
    convolution meets its ReLU and the two are fused into one quantised op.
    """
    from torch.ao.quantization.quantize_fx import prepare_fx

    folded = fold_batch_norms_(copy.deepcopy(trunk)).float().to(memory_format=torch.contiguous_format)
    graph_module = torch.fx.symbolic_trace(_FeatureMap(folded))
    for node in list(graph_module.graph.nodes):
        if node.op == "call_module" and isinstance(graph_module.get_submodule(node.target), nn.Identity):
            node.replace_all_uses_with(node.args[0])
            graph_module.graph.erase_node(node)
    graph_module.delete_all_unused_submodules()
    graph_module.recompile()
    device = folded.conv1.weight.device
    example = torch.zeros(1, folded.conv1.in_channels, 64, 64, device=device)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the FX API's deprecation notice, once per trunk
        return prepare_fx(graph_module, _qconfig_mapping(), (example,)).to(device)


def _observers(graph: torch.fx.GraphModule) -> list[ObserverBase]:
    """The activation observers of an observed graph, in graph order (the order of `ActivationRanges`)."""
    # By target, not `named_modules()`: an op that keeps its input's scale (max-pooling) shares its input's
    # observer object, which `named_modules()` lists once.
    modules = [graph.get_submodule(node.target) for node in graph.graph.nodes if node.op == "call_module"]
    return [module for module in modules if isinstance(module, ObserverBase)]


_OBSERVER_COUNTS: dict[tuple, int] = {}


def _observer_count(trunk: ResNetTrunk) -> int:
    """How many activations of `trunk` are quantised: traced once per architecture (its modules' names and
    types; f_v and f_t share one), not at every policy construction."""
    architecture = tuple((name, type(module).__name__) for name, module in trunk.named_modules())
    if architecture not in _OBSERVER_COUNTS:
        _OBSERVER_COUNTS[architecture] = len(_observers(_observed_graph(trunk)))
    return _OBSERVER_COUNTS[architecture]


class ActivationRanges(nn.Module):
    """The smallest and largest value each quantised activation of one trunk has taken (buffer `ranges`,
    (N, 2), saved with the weights), recorded by an `observing_trunk` while it computes the trunk on real
    inputs; `int8_trunk` quantises with them.

    Rows start at (+inf, -inf): not yet seen. The observed graph is rebuilt from the trunk when needed and
    never saved; only the ranges are state.
    """

    def __init__(self, trunk: ResNetTrunk):
        super().__init__()
        n = _observer_count(trunk)
        self.register_buffer("ranges", torch.tensor([[float("inf"), float("-inf")]]).repeat(n, 1))

    @property
    def calibrated(self) -> bool:
        return bool(torch.isfinite(self.ranges).all())

    def observing_trunk(self, trunk: ResNetTrunk) -> ObservingTrunk:
        """A float copy of `trunk` (batch norms folded) that widens these ranges at every call."""
        return ObservingTrunk(_observed_graph(trunk), self, trunk.out_channels)

    def int8_trunk(self, trunk: ResNetTrunk) -> Int8Trunk:
        """An int8 copy of `trunk` quantised with these ranges."""
        from torch.ao.quantization.quantize_fx import convert_fx

        if not self.calibrated:
            raise ValueError("ActivationRanges has not observed any input yet: nothing to quantise with.")
        graph = _observed_graph(trunk)
        observers = _observers(graph)
        if len(observers) != self.ranges.shape[0]:
            raise ValueError(
                f"The trunk has {len(observers)} quantised activations but `ranges` holds "
                f"{self.ranges.shape[0]}; they were recorded on another architecture."
            )
        for observer, (low, high) in zip(observers, self.ranges.float().cpu(), strict=True):
            observer.min_val.copy_(low)
            observer.max_val.copy_(high)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return Int8Trunk(convert_fx(graph), trunk.out_channels)


class _FloatTrunk(nn.Module):
    """`ResNetTrunk`'s interface over a graph that computes the feature map."""

    def __init__(self, graph: nn.Module, out_channels: int):
        super().__init__()
        self.graph = graph
        self.out_channels = out_channels

    def feature_map(self, x: Tensor) -> Tensor:
        """(B, 3, H, W) normalised images -> (B, C, H/32, W/32), float32."""
        return self.graph(x.float())

    def forward(self, x: Tensor) -> Tensor:
        """(B, 3, H, W) -> (B, C) pooled features (pooled in float32)."""
        return torch.flatten(F.adaptive_avg_pool2d(self.feature_map(x), 1), 1)


class ObservingTrunk(_FloatTrunk):
    """The trunk in float32, recording its activations' ranges into an `ActivationRanges` as it runs."""

    def __init__(self, graph: torch.fx.GraphModule, ranges: ActivationRanges, out_channels: int):
        super().__init__(graph, out_channels)
        self.observers = _observers(graph)
        self.__dict__["ranges"] = ranges  # not a submodule: the ranges belong to their owner's state dict

    @torch.no_grad()
    def feature_map(self, x: Tensor) -> Tensor:
        for observer in self.observers:
            observer.reset_min_max_vals()
        out = super().feature_map(x)
        target = self.ranges.ranges
        seen = torch.stack([torch.stack([o.min_val, o.max_val]) for o in self.observers]).to(target)
        target[:, 0] = torch.minimum(target[:, 0], seen[:, 0])
        target[:, 1] = torch.maximum(target[:, 1], seen[:, 1])
        return out


class Int8Trunk(_FloatTrunk):
    """A quantised trunk with `ResNetTrunk`'s interface: float images in, float feature maps out (the
    graph quantises its input and dequantises its output)."""

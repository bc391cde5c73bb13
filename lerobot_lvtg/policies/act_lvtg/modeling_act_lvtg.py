"""`act_lvtg`: LeRobot's Action Chunking Transformer with a tactile branch (stage 2 of the LVTG paper).

What changes from upstream `lerobot/policies/act/modeling_act.py` (v0.6.1), which is reused, not copied:

* `ACTLVTG(ACT)` builds ACT unchanged for the RGB cameras (`config.image_features` excludes the tactile
  keys), then adds a tactile branch whose tokens are appended to the transformer encoder's input through
  forward pre-hooks on `ACT.encoder` and `ACT.decoder` (the decoder's cross-attention needs the extended
  positional embedding). `ACT.forward` runs as is, so the loss (masked L1 over the chunk + beta * KL, the
  paper's L_policy) and the VAE are LeRobot's.
* Encoder token layout, S = 1 latent + 1 state (+1 env) + sum over RGB cameras of h*w feature cells
  (ACT's), followed by the tactile tokens:
    - "none": no tactile tokens; the model is LeRobot's ACT (same parameters, same outputs).
    - "raw", pooled: one token per tactile stream (global-average-pooled layer-4 ResNet feature).
    - "pretrained", pooled: one token for the frozen tactile embedding t = norm(g_t([f_t(T); q])) and one
      for the frozen visual embedding v = norm(g_v(f_v(I))) (paper Algorithm 1, z = concat(v, t, q); q is
      ACT's own state token).
    - "feature_map" adds, per tactile stream, its h*w layer-4 cells (e.g. 15*20 = 300 at 480x640).
    - `tactile_previous_frame` ("raw"): the same tokens, from a backbone whose input also holds the frame's
      change since the previous control step.
    - `previous_action_token` adds, last, one token for the previous command's lead over the state on
      the relative action joints.
  Pooled is the default: it is the paper's design and keeps attention cost independent of the tactile
  resolution (300 extra tokens per finger at 480x640 would triple the encoder sequence).
* `ACTLVTGPolicy(ACTPolicy)` swaps the model and, with `relative_action_joints`, wraps ACT's `forward`
  and `predict_action_chunk` to train on state-relative targets and hand out absolute ones
  (`relative_actions.py`); `select_action` (queue or temporal ensembling) is ACT's, except that the
  `reactive_action_joints` skip the ensembling; `get_optim_params` is ACT's (a frozen encoder has no
  trainable parameters, so it gets no LR group); with `ema_decay` it keeps a moving average of the
  trainable weights and predicts with it in eval mode (`weight_average.py`).
"""

from __future__ import annotations

import contextlib
import contextvars
import copy
import logging
from collections.abc import Iterator
from typing import Any

import einops
import torch
import torchvision
from lerobot.configs.types import NormalizationMode
from lerobot.policies.act.modeling_act import (
    ACT,
    ACTPolicy,
    ACTSinusoidalPositionEmbedding2d,
    ACTTemporalEnsembler,
)
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn
from torchvision.models._utils import IntermediateLayerGetter
from torchvision.ops.misc import FrozenBatchNorm2d

from lerobot_lvtg.encoder.int8_trunks import ActivationRanges, int8_supported
from lerobot_lvtg.policies.act_lvtg.bfloat16_trunks import (
    bfloat16_supported,
    bfloat16_trunks,
    onednn_enabled,
    run_in_bfloat16,
)
from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
from lerobot_lvtg.policies.act_lvtg.relative_actions import (
    MIN_OFFSET_STD,
    RelativeActionCodec,
    check_state_alignment,
    command_lead_statistics,
    offset_statistics,
    read_episode_columns,
    resolve_action_dims,
)
from lerobot_lvtg.policies.act_lvtg.steps_act_lvtg import raw_input_key
from lerobot_lvtg.policies.act_lvtg.weight_average import WeightAverage

logger = logging.getLogger(__name__)

# Set while a policy is rebuilt from a checkpoint: its weights (ACT's backbone, the tactile backbone, the
# frozen encoder) come from `model.safetensors`, so nothing may be downloaded to initialise them.
_FROM_CHECKPOINT: contextvars.ContextVar[bool] = contextvars.ContextVar(
    "act_lvtg_from_checkpoint", default=False
)

# Batch keys of the previous command and whether a row has one, split off `ACTION` by `forward`, and of its
# lead over the state (raw units) that `previous_action_token` encodes.
PREVIOUS_ACTION = "action.previous"
PREVIOUS_ACTION_VALID = "action.previous_valid"
PREVIOUS_ACTION_LEAD = "action.previous_lead"


def previous_frame_key(key: str) -> str:
    """Batch key of the frame one control step before that of tactile key `key` (`tactile_previous_frame`)."""
    return f"{key}.previous_frame"


@contextlib.contextmanager
def _building_from_checkpoint() -> Iterator[None]:
    token = _FROM_CHECKPOINT.set(True)
    try:
        yield
    finally:
        _FROM_CHECKPOINT.reset(token)


class RunningInputNorm(nn.Module):
    """Per-channel standardisation of an image stream with statistics of that stream itself.

    The mean and variance are accumulated (exactly, Chan et al.'s parallel update) over every training
    batch and saved with the weights; training and evaluation both normalise with the accumulated values,
    so the two agree. Tactile frames are never normalised with ImageNet RGB statistics.
    """

    def __init__(self, channels: int = 3):
        super().__init__()
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(channels, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(channels, dtype=torch.float64))

    def forward(self, x: Tensor) -> Tensor:  # x: (B, C, H, W)
        """Standardised `x`; in training mode its pixels are first added to the statistics."""
        if self.training:
            with torch.no_grad():
                flat = x.detach().transpose(0, 1).reshape(x.shape[1], -1).double()  # (C, B*H*W)
                n = flat.shape[1]
                batch_mean = flat.mean(1)
                batch_m2 = ((flat - batch_mean[:, None]) ** 2).sum(1)
                total = self.count + n
                delta = batch_mean - self.mean
                self.mean += delta * n / total
                self.m2 += batch_m2 + delta**2 * self.count * n / total
                self.count.copy_(total)
        return self.standardise(x)

    def standardise(self, x: Tensor, centre: bool = True) -> Tensor:
        """`x` standardised with the statistics as they are (never updated); `centre=False` only divides by
        the standard deviation, for differences of two frames."""
        if self.count < 2:
            return x
        std = (self.m2 / (self.count - 1)).sqrt().clamp_min(1e-6).to(x.dtype)[None, :, None, None]
        return (x - self.mean.to(x.dtype)[None, :, None, None]) / std if centre else x / std


def _resnet_trunk(name: str, weights: str | None, frozen_bn: bool) -> tuple[nn.Module, int]:
    """A torchvision ResNet up to layer4 and its channel count. Offline-safe when `weights` is None.

    `frozen_bn` for ImageNet-initialised backbones, as in ACT's RGB backbone; from random weights the batch
    norms train (a from-scratch ResNet needs real normalisation). It follows the config, not `weights`, so
    a checkpoint rebuilt without downloading has the same layers.
    """
    norm_layer = FrozenBatchNorm2d if frozen_bn else nn.BatchNorm2d
    model = getattr(torchvision.models, name)(weights=weights, norm_layer=norm_layer)
    return IntermediateLayerGetter(model, return_layers={"layer4": "feature_map"}), model.fc.in_features


def _widen_first_convolution(trunk: nn.Module, in_channels: int, zero_new: bool) -> None:
    """Give the ResNet trunk's first convolution `in_channels` inputs; the first three keep their weights.

    `zero_new` (an ImageNet-initialised trunk) starts the new channels at zero, so the widened trunk first
    computes what the pretrained one does; from random weights they keep their own random init.
    """
    old = trunk.conv1
    new = nn.Conv2d(
        in_channels, old.out_channels, old.kernel_size, old.stride, old.padding, bias=old.bias is not None
    )
    with torch.no_grad():
        if zero_new:
            new.weight.zero_()
        new.weight[:, : old.in_channels] = old.weight
    trunk.conv1 = new


class RawTactileTokens(nn.Module):
    """The "raw" tactile branch: ResNet tactile backbone(s) trained with the policy, no pretraining."""

    def __init__(self, config: ACTLVTGConfig, weights: str | None):
        super().__init__()
        self.keys = list(config.tactile_features)
        self.feature_map_tokens = config.tactile_tokens == "feature_map"
        self.previous_frame = config.tactile_previous_frame
        self.input_norm = nn.ModuleList(RunningInputNorm(3) for _ in self.keys)
        n_backbones = 1 if config.tactile_shared_backbone else len(self.keys)
        frozen_bn = config.tactile_pretrained_backbone_weights is not None
        trunks = [_resnet_trunk(config.tactile_backbone, weights, frozen_bn) for _ in range(n_backbones)]
        if self.previous_frame:  # 3 channels of the frame, 3 of its change since the previous step
            for trunk, _ in trunks:
                _widen_first_convolution(trunk, 6, zero_new=weights is not None)
        self.backbones = nn.ModuleList(trunk for trunk, _ in trunks)
        channels = trunks[0][1]
        self.proj = nn.Conv2d(channels, config.dim_model, kernel_size=1)
        # Which finger a token comes from (the backbone may be shared).
        self.key_embed = nn.Embedding(len(self.keys), config.dim_model)
        if self.feature_map_tokens:
            self.pos_2d = ACTSinusoidalPositionEmbedding2d(config.dim_model // 2)

    def _feature_maps(self, xs: list[Tensor]) -> list[Tensor]:
        """Layer-4 maps of every stream. In eval mode, fingers of one size that share the backbone go
        through it as one batch (same result: the batch norms use their running statistics); in training
        each stream is its own batch, so the batch-norm statistics stay per finger."""
        shared = len(self.backbones) == 1
        if shared and not self.training and len(xs) > 1 and len({x.shape for x in xs}) == 1:
            return list(self.backbones[0](torch.cat(xs))["feature_map"].chunk(len(xs)))
        return [self.backbones[min(i, len(self.backbones) - 1)](x)["feature_map"] for i, x in enumerate(xs)]

    def _with_change(self, i: int, batch: dict[str, Tensor], x: Tensor) -> Tensor:
        """Stream i's standardised frame `x` and its change since the previous step, (x_t - x_{t-1}) / std
        (in the frame's own units), as one 6-channel input. A batch without the previous frame has no
        change to show: zeros, as at an episode's first step."""
        key = self.keys[i]
        previous = batch.get(previous_frame_key(key))
        if previous is None:
            return torch.cat([x, torch.zeros_like(x)], 1)
        return torch.cat([x, self.input_norm[i].standardise(batch[key] - previous, centre=False)], 1)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """Tokens (T, B, D), their positional embeddings (T, 1, D) and which are tactile (T,) bool."""
        tokens, pos = [], []
        xs = [self.input_norm[i](batch[key]) for i, key in enumerate(self.keys)]  # (B, 3, H_k, W_k) each
        if self.previous_frame:
            xs = [self._with_change(i, batch, x) for i, x in enumerate(xs)]  # (B, 6, H_k, W_k) each
        for i, fmap in enumerate(self._feature_maps(xs)):  # (B, C, h, w)
            key_pos = self.key_embed.weight[i][None, None]  # (1, 1, D)
            if self.feature_map_tokens:
                cells = einops.rearrange(self.proj(fmap), "b d h w -> (h w) b d")
                cell_pos = einops.rearrange(self.pos_2d(fmap).to(fmap.dtype), "1 d h w -> (h w) 1 d")
                tokens.append(cells)
                pos.append(cell_pos + key_pos)
            else:
                pooled = fmap.mean(dim=(2, 3), keepdim=True)  # (B, C, 1, 1)
                tokens.append(self.proj(pooled).flatten(1)[None])  # (1, B, D)
                pos.append(key_pos)
        tokens = torch.cat(tokens)
        return tokens, torch.cat(pos), torch.ones(tokens.shape[0], dtype=torch.bool, device=tokens.device)


class FrozenEncoderTokens(nn.Module):
    """The "pretrained" tactile branch: tokens from the frozen LVTG encoder.

    The encoder is kept in eval mode and run without gradients (no backward through it); only the
    projections from its embedding space to ACT's `dim_model` are trained. With `tactile_encoder_finetune`
    the tactile tower (f_t, g_t) trains with the policy too; its batch norms keep their statistics.
    """

    def __init__(self, config: ACTLVTGConfig, encoder: nn.Module):
        super().__init__()
        self.encoder = encoder
        self.finetune = config.tactile_encoder_finetune
        for p in self.encoder.parameters():
            p.requires_grad_(False)
        if self.finetune:
            encoder.f_t.requires_grad_(True)
            encoder.g_t.requires_grad_(True)
        enc_cfg = encoder.config
        self.tactile_keys = list(config.tactile_features)
        self.visual_key = enc_cfg.visual_key
        self.use_visual = config.tactile_use_visual_embedding
        self.feature_map_tokens = config.tactile_tokens == "feature_map"
        self.cache_features = config.tactile_cache_features
        self.bfloat16_trunks = config.inference_bfloat16_trunks
        embed_dim = enc_cfg.embed_dim
        d = config.dim_model
        self.tactile_proj = nn.Linear(embed_dim, d)
        self.visual_proj = nn.Linear(embed_dim, d) if self.use_visual else None
        n_1d = 2 if self.use_visual else 1
        self.pos_embed = nn.Embedding(n_1d, d)
        if self.feature_map_tokens:
            with torch.no_grad():
                probe = {k: torch.zeros(1, *config.tactile_features[k].shape) for k in self.tactile_keys}
                channels = {k: v.shape[1] for k, v in self.encoder.tactile_feature_maps(probe).items()}
            self.fmap_proj = nn.ModuleList(nn.Conv2d(channels[k], d, 1) for k in self.tactile_keys)
            self.key_embed = nn.Embedding(len(self.tactile_keys), d)
            self.pos_2d = ACTSinusoidalPositionEmbedding2d(d // 2)
        # Frame index -> (t, v) embeddings; filled during training when `tactile_cache_features`.
        self._cache: dict[int, Tensor] = {}
        # The range of every activation of the frozen trunks over the frames they encode in training, for
        # `inference_int8_encoder` (saved with the weights, so any later checkpoint can switch to int8).
        trunks = ("f_t", "f_v") if self.use_visual else ("f_t",)
        self.activation_ranges = nn.ModuleDict(
            {name: ActivationRanges(getattr(encoder, name)) for name in trunks}
        )
        # Without the visual embedding f_v never runs: "all" is then f_t alone.
        wanted = {"off": (), "tactile": ("f_t",), "all": ("f_t", "f_v")}[config.inference_int8_encoder]
        self.int8_trunks = tuple(name for name in wanted if name in self.activation_ranges)
        # The encoder only ever runs forward, so a copy with its batch norms folded into the convolutions
        # runs it (`LVTGEncoder.folded_for_inference`): built on first use, again after a state-dict load
        # or a move to another device or dtype; in training its trunks also record the activation ranges.
        # Not submodules: the checkpoint holds `encoder` alone.
        self._folded: tuple[nn.Module, tuple] | None = None
        self._observing: tuple[nn.Module, tuple] | None = None
        self.register_load_state_dict_post_hook(self._drop_copies)
        self._int8_warned = False

    @staticmethod
    def _drop_copies(module: FrozenEncoderTokens, _keys) -> None:
        module._folded = module._observing = None

    def train(self, mode: bool = True) -> FrozenEncoderTokens:
        super().train(mode)
        self.encoder.eval()  # frozen: its batch norms and dropout never switch to training behaviour
        return self

    def _placement(self) -> tuple:
        """What the encoder's copies depend on: device, dtype and layout of its weights, and their versions
        while fine-tuning (an optimiser step updates them in place and bumps the version counters)."""
        reference = next(p for p in self.encoder.parameters() if p.ndim == 4)  # a convolution weight
        versions = sum(p._version for p in self.encoder.parameters()) if self.finetune else 0
        # The copy follows the encoder's weight layout (channels-last while the policy is in CPU eval mode).
        layout = torch.contiguous_format if reference.is_contiguous() else torch.channels_last
        return reference.device, reference.dtype, layout, versions

    def inference_encoder(self) -> nn.Module:
        """The frozen encoder with its batch norms folded (the same function up to float rounding), with the
        trunks `inference_int8_encoder` names in int8 where that is possible."""
        placement = self._placement()
        int8 = self._int8_trunk_names(placement[0])
        # The int8 copies depend on the ranges' values too (by value: no version counters on inference tensors).
        placement = (
            *placement,
            *(tuple(self.activation_ranges[name].ranges.flatten().tolist()) for name in int8),
        )
        if self._folded is None or self._folded[1] != placement:
            folded = self.encoder.folded_for_inference().to(memory_format=placement[2])
            for name in int8:
                setattr(folded, name, self.activation_ranges[name].int8_trunk(getattr(self.encoder, name)))
            if self.bfloat16_trunks:
                for name in ("f_v", "f_t"):
                    if name not in int8:
                        run_in_bfloat16(getattr(folded, name))
            self._folded = (folded, placement)
        return self._folded[0]

    def _int8_trunk_names(self, device: torch.device) -> tuple[str, ...]:
        """The trunks to run in int8: those `inference_int8_encoder` names, on CPU, once calibrated (else
        none, said once)."""
        if not self.int8_trunks:
            return ()
        reason = None
        if device.type != "cpu" or not int8_supported():
            reason = f"PyTorch has no int8 kernels for {device.type!r} here"
        elif not all(self.activation_ranges[name].calibrated for name in self.int8_trunks):
            reason = (
                "the checkpoint holds no activation ranges for them (trained before the ranges were recorded, "
                "or its encoder never ran in training)"
            )
        if reason is None:
            return self.int8_trunks
        if not self._int8_warned:
            logger.warning("`inference_int8_encoder`: %s; the encoder's trunks stay float32.", reason)
            self._int8_warned = True
        return ()

    def observing_encoder(self) -> nn.Module:
        """The folded encoder, float32, whose trunks widen `activation_ranges` as they encode (training)."""
        placement = self._placement()
        if self._observing is None or self._observing[1] != placement:
            observing = self.encoder.folded_for_inference()
            for name, ranges in self.activation_ranges.items():
                setattr(observing, name, ranges.observing_trunk(getattr(self.encoder, name)))
            self._observing = (observing, placement)
        return self._observing[0]

    def _frozen_copy(self) -> nn.Module:
        """The folded encoder that computes the frozen branch: observing in training, else for inference."""
        return self.observing_encoder() if self.training else self.inference_encoder()

    def _embed(self, batch: dict[str, Tensor], encoder: nn.Module | None = None) -> Tensor:
        """(B, 2, E): the tactile and visual embeddings (t, v) of each sample, by `encoder` (default: the
        folded copy, observing in training)."""
        encoder = encoder if encoder is not None else self._frozen_copy()
        tactile = {k: batch[k] for k in self.tactile_keys}
        state = batch[raw_input_key(OBS_STATE)]
        t = encoder.encode_tactile(tactile, state)
        v = encoder.encode_visual(batch[raw_input_key(self.visual_key)]) if self.use_visual else t
        return torch.stack([t, v], dim=1)

    @torch.no_grad()
    def embeddings(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, 2, E) embeddings, from the per-frame cache where allowed (training, frames with an index)."""
        use_cache = self.cache_features and self.training and "index" in batch
        if not use_cache:
            return self._embed(batch)
        index = batch["index"].reshape(-1).tolist()
        missing = [i for i, idx in enumerate(index) if idx not in self._cache]
        if missing:
            sel = torch.tensor(missing, device=batch[OBS_STATE].device)
            sub = {
                k: v.index_select(0, sel) for k, v in batch.items() if isinstance(v, Tensor) and v.ndim > 0
            }
            for row, emb in zip(missing, self._embed(sub), strict=True):
                self._cache[index[row]] = emb
        return torch.stack([self._cache[idx] for idx in index])

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """Tokens (T, B, D), positional embeddings (T, 1, D) and which are tactile (T,) bool."""
        training_tower = self.finetune and self.training
        # Fine-tuning: t with gradients to f_t and g_t from the unfolded tower (its weights change every step).
        emb = (
            self._embed(batch, self.encoder) if training_tower else self.embeddings(batch).detach()
        )  # (B, 2, E)
        tokens = [self.tactile_proj(emb[:, 0])[None]]
        is_tactile = [True]
        if self.visual_proj is not None:
            tokens.append(self.visual_proj(emb[:, 1])[None])
            is_tactile.append(False)
        pos = [self.pos_embed.weight[:, None]]  # (n_1d, 1, D)
        if self.feature_map_tokens:
            encoder = self.encoder if training_tower else self._frozen_copy()
            with torch.set_grad_enabled(training_tower):
                fmaps = encoder.tactile_feature_maps({k: batch[k] for k in self.tactile_keys})
            for i, key in enumerate(self.tactile_keys):
                fmap = fmaps[key] if training_tower else fmaps[key].detach()
                tokens.append(einops.rearrange(self.fmap_proj[i](fmap), "b d h w -> (h w) b d"))
                is_tactile.extend([True] * tokens[-1].shape[0])
                cell_pos = einops.rearrange(self.pos_2d(fmap).to(fmap.dtype), "1 d h w -> (h w) 1 d")
                pos.append(cell_pos + self.key_embed.weight[i][None, None])
        tokens = torch.cat(tokens)
        return tokens, torch.cat(pos), torch.tensor(is_tactile, device=tokens.device)


class PreviousCommandToken(nn.Module):
    """One encoder token for how far the previous command leads the measured state on the relative action
    joints (`previous_action_token`), standardised by the training dataset's statistics (buffers, saved
    with the weights)."""

    def __init__(self, n_dims: int, dim_model: int):
        super().__init__()
        self.register_buffer("lead_mean", torch.zeros(n_dims))
        self.register_buffer("lead_std", torch.ones(n_dims))
        self.proj = nn.Linear(n_dims, dim_model)
        self.pos_embed = nn.Embedding(1, dim_model)

    def set_statistics(self, mean, std) -> None:
        self.lead_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.lead_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(MIN_OFFSET_STD))

    def forward(self, lead: Tensor) -> tuple[Tensor, Tensor]:
        """`lead` (B, n) in raw units -> the token (1, B, D) and its positional embedding (1, 1, D)."""
        standardised = (lead - self.lead_mean) / self.lead_std
        return self.proj(standardised.to(self.proj.weight.dtype))[None], self.pos_embed.weight[:, None]


def load_tactile_encoder(config: ACTLVTGConfig) -> nn.Module:
    """The LVTG encoder for "pretrained" mode, checked against the policy's inputs.

    Fresh policy: loaded from `tactile_encoder_path` and its config recorded in `tactile_encoder_config`.
    From a checkpoint (or once the config is recorded): rebuilt from `tactile_encoder_config` with no
    download; the weights then come from the policy's own `model.safetensors`.
    """
    from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder

    from_checkpoint = _FROM_CHECKPOINT.get() or config.pretrained_path is not None
    if config.tactile_encoder_config is not None:
        encoder = LVTGEncoder(dict(config.tactile_encoder_config), load_backbone_weights=False)
    elif from_checkpoint:
        raise ValueError(
            "This act_lvtg checkpoint has `tactile_mode='pretrained'` but no `tactile_encoder_config` (recorded "
            "when a policy is first built from `tactile_encoder_path`), so its frozen encoder cannot be rebuilt "
            "without fetching it; its config.json was edited or written by other code."
        )
    else:
        from lerobot_lvtg.utils.paths import require_local_or_hub_path

        require_local_or_hub_path(config.tactile_encoder_path, "tactile_encoder_path")
        logger.info("Loading the frozen LVTG encoder from %s", config.tactile_encoder_path)
        encoder = LVTGEncoder.from_pretrained(config.tactile_encoder_path)
        config.tactile_encoder_config = encoder.config.to_dict()
    check_encoder_matches(config, encoder)
    return encoder


def check_encoder_matches(config: ACTLVTGConfig, encoder: nn.Module) -> None:
    """Raise a ValueError naming the key when the encoder does not fit the policy's inputs."""
    enc = encoder.config
    source = config.tactile_encoder_path or "tactile_encoder_config"
    policy_keys = set(config.tactile_features)
    if set(enc.tactile_keys) != policy_keys:
        raise ValueError(
            f"The LVTG encoder {source!r} was trained on tactile keys {sorted(enc.tactile_keys)} but the "
            f"policy's tactile inputs are {sorted(policy_keys)}; missing from the dataset: "
            f"{sorted(set(enc.tactile_keys) - policy_keys)}, not used by the encoder: "
            f"{sorted(policy_keys - set(enc.tactile_keys))}."
        )
    if config.tactile_use_visual_embedding and enc.visual_key not in config.image_features:
        raise ValueError(
            f"The LVTG encoder {source!r} encodes the visual key {enc.visual_key!r}, which is not among the "
            f"policy's RGB inputs {sorted(config.image_features)}."
        )
    if config.tactile_embed_dim is not None and enc.embed_dim != config.tactile_embed_dim:
        raise ValueError(
            f"The LVTG encoder {source!r} has embed_dim={enc.embed_dim} but `tactile_embed_dim` is "
            f"{config.tactile_embed_dim}."
        )
    state = config.robot_state_feature
    enc_state_dim = getattr(enc, "state_dim", None)
    if state is None:
        raise ValueError(f"The LVTG encoder conditions on {OBS_STATE!r}, which the dataset lacks.")
    if enc_state_dim is not None and enc_state_dim != state.shape[0]:
        raise ValueError(
            f"The LVTG encoder {source!r} expects {enc.state_key!r} of size {enc_state_dim} but the "
            f"dataset's {OBS_STATE!r} has size {state.shape[0]}."
        )


class ACTLVTG(ACT):
    """ACT plus tactile tokens appended to the transformer encoder's input (see the module docstring)."""

    def __init__(self, config: ACTLVTGConfig):
        from_checkpoint = _FROM_CHECKPOINT.get()
        act_config = config
        if from_checkpoint and config.pretrained_backbone_weights is not None:
            # ACT would fetch ImageNet weights that the checkpoint overwrites anyway.
            act_config = copy.copy(config)
            act_config.pretrained_backbone_weights = None
        super().__init__(act_config)
        self.config = config
        self.tactile_branch: nn.Module | None = None
        if config.tactile_mode == "raw":
            weights = None if from_checkpoint else config.tactile_pretrained_backbone_weights
            self.tactile_branch = RawTactileTokens(config, weights)
        elif config.tactile_mode == "pretrained":
            self.tactile_branch = FrozenEncoderTokens(config, load_tactile_encoder(config))
        self.command_token: PreviousCommandToken | None = None
        if config.previous_action_token:
            dims = resolve_action_dims(
                config.relative_action_joints, config.action_feature_names, config.action_feature.shape[0]
            )
            self.command_token = PreviousCommandToken(len(dims), config.dim_model)
        if config.inference_bfloat16_trunks:
            # ACT's RGB backbone and the raw tactile trunks; the frozen encoder's folded copy is switched
            # where it is built (`FrozenEncoderTokens.inference_encoder`).
            for trunk in [getattr(self, "backbone", None), *getattr(self.tactile_branch, "backbones", [])]:
                if trunk is not None:
                    run_in_bfloat16(trunk)
        self._extra: tuple[Tensor, Tensor] | None = None
        if self.tactile_branch is not None or self.command_token is not None:
            self.encoder.register_forward_pre_hook(self._extend_encoder_input, with_kwargs=True)
            self.decoder.register_forward_pre_hook(self._extend_decoder_memory_pos, with_kwargs=True)

    def _extend_encoder_input(self, module, args, kwargs):
        # ACT.forward calls self.encoder(tokens, pos_embed=pos) in `ACT.forward`: append ours.
        if self._extra is None:
            return None
        tokens, pos = self._extra
        (x,) = args
        kwargs = dict(kwargs, pos_embed=torch.cat([kwargs["pos_embed"], pos]))
        return (torch.cat([x, tokens]),), kwargs

    def _extend_decoder_memory_pos(self, module, args, kwargs):
        # The decoder cross-attends to the encoder output, which now includes our tokens (`ACT.forward`).
        if self._extra is None:
            return None
        _, pos = self._extra
        kwargs = dict(kwargs, encoder_pos_embed=torch.cat([kwargs["encoder_pos_embed"], pos]))
        return args, kwargs

    def _apply_diagnostic(self, tokens: Tensor, is_tactile: Tensor) -> Tensor:
        """Evaluation-time ablation of the tactile tokens (rows of `tokens` (T, B, D) where `is_tactile`).

        Only touch is ablated: the frozen visual-embedding token of "pretrained" mode is left as is.
        """
        mode = self.config.tactile_diagnostic
        if self.training or mode == "none":
            return tokens
        if mode == "zero":
            ablated = torch.zeros_like(tokens)
        else:
            batch_size = tokens.shape[1]
            if batch_size < 2:
                raise ValueError("`tactile_diagnostic='shuffle'` needs a batch of at least 2 observations.")
            # A random cyclic shift: every sample gets another sample's touch (no sample keeps its own).
            shift = int(torch.randint(1, batch_size, (1,)))
            ablated = tokens.roll(shifts=shift, dims=1)
        return torch.where(is_tactile[:, None, None], ablated, tokens)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, tuple[Tensor, Tensor] | tuple[None, None]]:
        """ACT's forward with the tactile tokens (and the previous command's token) added.

        `batch` is ACT's (see `ACT.forward`) plus each tactile key as a (B, 3, H_k, W_k) float image, in
        "pretrained" mode the preprocessor's un-normalised copies of the encoder's inputs
        (`observation.lvtg_raw.*`), and with `previous_action_token` the previous command's lead over the
        state (`PREVIOUS_ACTION_LEAD`, which the policy adds).
        """
        tokens, pos = [], []
        if self.tactile_branch is not None:
            tactile, tactile_pos, is_tactile = self.tactile_branch(batch)
            tokens.append(self._apply_diagnostic(tactile, is_tactile))
            pos.append(tactile_pos.to(tactile.dtype))
        if self.command_token is not None:
            if PREVIOUS_ACTION_LEAD not in batch:
                raise ValueError(
                    f"`previous_action_token=true` needs {PREVIOUS_ACTION_LEAD!r} in the batch, which "
                    "`ACTLVTGPolicy.forward` and `predict_action_chunk` add: call the policy, not its model."
                )
            command, command_pos = self.command_token(batch[PREVIOUS_ACTION_LEAD])
            tokens.append(command)
            pos.append(command_pos.to(command.dtype))
        if not tokens:
            return super().forward(batch)
        self._extra = (torch.cat(tokens), torch.cat(pos))
        try:
            return super().forward(batch)
        finally:
            self._extra = None


def split_previous_action(batch: dict[str, Tensor], chunk_size: int) -> dict[str, Tensor]:
    """`ACTION` (B, 1 + chunk, A) from `action_delta_indices` starting at -1 -> the chunk, its padding
    mask, and the previous command with its validity (not padded: the frame is not an episode's first).

    Raises:
        ValueError: the action holds just the chunk (a dataset built without the policy's delta indices).
    """
    actions = batch[ACTION]
    if actions.shape[1] != chunk_size + 1:
        raise ValueError(
            f"`relative_action_anchor='previous_action'` needs {ACTION!r} with the previous step and the "
            f"chunk ({chunk_size + 1} steps: the policy's `action_delta_indices`), got {actions.shape[1]}."
        )
    is_pad = batch["action_is_pad"]
    return {
        ACTION: actions[:, 1:],
        "action_is_pad": is_pad[:, 1:],
        PREVIOUS_ACTION: actions[:, 0],
        PREVIOUS_ACTION_VALID: ~is_pad[:, 0],
    }


def split_observation_history(batch: dict[str, Tensor], config: ACTLVTGConfig) -> dict[str, Tensor]:
    """Observations with a time axis (from `observation_delta_indices` = [-1, 0]) -> the current step of
    every input, plus the previous frame of each tactile key under `previous_frame_key`.

    LeRobot yields the history for every observation key; only the tactile frames' is used. At an
    episode's first frame the dataset repeats that frame (padded), which makes its change zero, as at a
    policy's first step after `reset()`. Inputs without a time axis are left as they are.
    """
    out = dict(batch)
    tactile = set(config.tactile_features)
    for key, feature in (config.input_features or {}).items():
        value = batch.get(key)
        if not isinstance(value, Tensor) or value.ndim != len(feature.shape) + 2:
            continue
        if key in tactile:
            out[previous_frame_key(key)] = value[:, 0]
        out[key] = value[:, -1]
    return out


class ACTLVTGPolicy(ACTPolicy):
    """LeRobot's `ACTPolicy` running `ACTLVTG`; everything but the model is ACT's."""

    config_class = ACTLVTGConfig
    name = "act_lvtg"

    def __init__(
        self,
        config: ACTLVTGConfig,
        dataset_stats: dict[str, dict[str, Tensor]] | None = None,
        dataset_meta: Any | None = None,
        **kwargs,
    ):
        # ACTPolicy.__init__ would build a plain ACT first; these are its lines with our model instead.
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self.config = config
        self.model = ACTLVTG(config)
        self.relative_actions = self._make_relative_action_codec(dataset_stats, dataset_meta)
        if config.temporal_ensemble_coeff is not None:
            self.temporal_ensembler = ACTTemporalEnsembler(config.temporal_ensemble_coeff, config.chunk_size)
        self.reactive_dims = self._resolve_reactive_dims()
        self.loss_weights = self._resolve_loss_weights()
        self.weight_average = None
        if config.ema_decay is not None:
            self.weight_average = WeightAverage(
                self._averaged_tensors, config.ema_decay, config.ema_warmup_power
            )
        self._weight_layout = torch.contiguous_format
        self.reset()

    def _averaged_tensors(self) -> dict[str, Tensor]:
        """What `ema_decay` averages: the trainable weights, and the batch norms' running statistics.

        The statistics track the live weights' activations; averaged weights normalised with them see the
        wrong mean and scale in every trained batch norm (measured on pour: held-out gripper error 0.68 mm
        against 0.40 for the live weights of the same training), so they are averaged alongside.
        """
        tensors: dict[str, Tensor] = {n: p for n, p in self.model.named_parameters() if p.requires_grad}
        for module_name, module in self.model.named_modules():
            if isinstance(module, nn.modules.batchnorm._BatchNorm) and module.track_running_stats:
                tensors[f"{module_name}.running_mean"] = module.running_mean
                tensors[f"{module_name}.running_var"] = module.running_var
        return tensors

    def train(self, mode: bool = True) -> ACTLVTGPolicy:
        """`nn.Module.train`, and the weights that go with it: the averaged weights in eval mode
        (`ema_decay`), and the convolution weights channels-last in eval mode on CPU
        (`inference_channels_last`). `ACTPolicy.select_action` calls `eval()` every step, so what is
        already in place is left alone."""
        super().train(mode)
        if not hasattr(self, "_weight_layout"):  # during __init__
            return self
        if self.weight_average is not None and mode:
            self.weight_average.restore()
        elif self.weight_average is not None:
            self.weight_average.apply()
        inference_cl = not mode and self._on_cpu() and self.config.inference_channels_last
        layout = torch.channels_last if inference_cl else torch.contiguous_format
        if layout != self._weight_layout:
            self.model.to(memory_format=layout)  # 4-D tensors only: the convolution weights
            self._weight_layout = layout
        return self

    def _on_cpu(self) -> bool:
        """Whether the model's weights are on the CPU, where both inference speed-ups apply."""
        return next(self.model.parameters()).device.type == "cpu"

    def _resolve_reactive_dims(self) -> list[int]:
        """The action dimensions of `reactive_action_joints`; refused without temporal ensembling."""
        config = self.config
        dims = resolve_action_dims(
            config.reactive_action_joints,
            config.action_feature_names,
            config.action_feature.shape[0],
            field="reactive_action_joints",
        )
        if dims and config.temporal_ensemble_coeff is None:
            raise ValueError(
                f"`reactive_action_joints={config.reactive_action_joints}` takes those dimensions from a fresh "
                "chunk every control step, which only temporal ensembling predicts: set "
                "`temporal_ensemble_coeff` (and `n_action_steps=1`), or `reactive_action_joints=[]`."
            )
        return dims

    def _resolve_loss_weights(self) -> Tensor | None:
        """`action_loss_weights` as one weight per action dimension (None: ACT's unweighted loss)."""
        config = self.config
        if not config.action_loss_weights:
            return None
        weights = torch.ones(config.action_feature.shape[0])
        for name, weight in config.action_loss_weights.items():
            if not weight > 0:
                raise ValueError(f"`action_loss_weights` of {name!r} must be positive, got {weight}.")
            dims = resolve_action_dims(
                [name], config.action_feature_names, len(weights), field="action_loss_weights"
            )
            weights[dims] = float(weight)
        return weights

    @contextlib.contextmanager
    def _weighted_l1(self, batch: dict[str, Tensor]) -> Iterator[dict[str, Tensor]]:
        """ACT's `forward` with its L1 term weighted per action dimension, without re-deriving its loss.

        L1 is homogeneous, so w * |a - a_hat| = |w a - w a_hat|: ACT's loss gets targets scaled by w, and a
        forward hook scales the model's predicted chunk by w. A pre-hook hands the model the unscaled
        targets, which its VAE encoder reads, so the network computes exactly what it computes unweighted.
        """
        weights = self.loss_weights.to(batch[ACTION].device)
        unscaled = batch[ACTION]

        def model_inputs(module, args):
            return (dict(args[0], **{ACTION: unscaled}), *args[1:])

        def scaled_prediction(module, args, output):
            actions_hat, latent = output
            return actions_hat * weights, latent

        hooks = [
            self.model.register_forward_pre_hook(model_inputs),
            self.model.register_forward_hook(scaled_prediction),
        ]
        try:
            yield dict(batch, **{ACTION: unscaled * weights})
        finally:
            for hook in hooks:
                hook.remove()

    def update(self) -> None:
        """Called by `lerobot-train` after every optimiser step: moves the weight average (`ema_decay`)."""
        if self.weight_average is not None:
            self.weight_average.update()

    def _save_pretrained(self, save_directory, state_dict=None) -> None:
        """LeRobot's save, always with the trained weights as the parameters and their average in the
        buffers, whichever mode the policy is in, so that loading and `--resume` read them the same way."""
        averaged = self.weight_average is not None and self.weight_average.applied
        if averaged:
            self.weight_average.restore()
        try:
            super()._save_pretrained(save_directory, state_dict=state_dict)
        finally:
            if averaged:
                self.weight_average.apply()

    def reset(self):
        """ACT's `reset` (action queue, temporal ensembler), and no previous command: the next chunk of an
        action anchored at the previous command (`relative_action_anchor`) is anchored at the state."""
        super().reset()
        self.set_previous_action(None)
        self._previous_tactile: dict[str, Tensor] | None = None
        if not self.training and isinstance(self.model.tactile_branch, FrozenEncoderTokens):
            # Build the frozen encoder's inference copy now, before an episode starts, rather than at its
            # first control step (folding takes about 0.1 s, the int8 copies about 1 s more).
            self.model.tactile_branch.inference_encoder()

    def set_previous_action(self, action: Tensor | None, valid: Tensor | None = None) -> None:
        """The normalised command (B, A) issued one control step before the next prediction, which anchors
        the `relative_action_joints` under `relative_action_anchor="previous_action"`; `valid` (B,) bool
        marks the rows that have one (the others anchor at the state). `select_action` sets it itself."""
        self._previous_action = None if action is None else (action, valid)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor]) -> Tensor:
        """ACT's `select_action`; under temporal ensembling the `reactive_action_joints` dimensions are the
        newest chunk's first action instead of the ensemble's (the ensembler still sees the whole chunk)."""
        if not self.reactive_dims:
            action = super().select_action(batch)
        else:
            self.eval()
            actions = self.predict_action_chunk(batch)
            action = self.temporal_ensembler.update(actions).clone()
            action[:, self.reactive_dims] = actions[:, 0, self.reactive_dims]
        self.set_previous_action(action.clone())  # the caller's postprocessor may work in place
        self._remember_tactile(batch)
        return action

    def _remember_tactile(self, batch: dict[str, Tensor]) -> None:
        """Keep this step's tactile frames: the next prediction's previous frames (`tactile_previous_frame`).
        Recorded at every `select_action`, also where ACT's action queue serves the step without a new
        chunk, so the previous frame is always one control step old. `predict_action_chunk` called on
        its own reads them but records nothing (as with `set_previous_action`)."""
        if self.config.tactile_previous_frame:
            batch = split_observation_history(batch, self.config)
            self._previous_tactile = {key: batch[key].clone() for key in self.config.tactile_features}

    def _with_previous_tactile(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """The batch with each tactile key's previous frame: the dataset's (time axis), else the one
        `select_action` saw last, else (first step, or another batch size) the frame itself."""
        batch = split_observation_history(batch, self.config)  # a new dict: filled in place below
        remembered = self._previous_tactile or {}
        for key in self.config.tactile_features:
            if previous_frame_key(key) in batch:
                continue
            previous = remembered.get(key)
            usable = previous is not None and previous.shape == batch[key].shape
            batch[previous_frame_key(key)] = previous.to(batch[key].device) if usable else batch[key]
        return batch

    def _make_relative_action_codec(self, dataset_stats, dataset_meta) -> RelativeActionCodec | None:
        """The codec of `relative_action_joints`, with statistics from the dataset when built from scratch
        (from a checkpoint they are buffers in `model.safetensors`)."""
        config = self.config
        action_dim = config.action_feature.shape[0]
        dims = resolve_action_dims(config.relative_action_joints, config.action_feature_names, action_dim)
        if not dims:
            return None
        if config.robot_state_feature is None:
            raise ValueError(f"`relative_action_joints` needs {OBS_STATE!r} among the inputs.")
        codec = RelativeActionCodec(dims, config.chunk_size)
        if _FROM_CHECKPOINT.get() or config.pretrained_path is not None:
            return codec
        meta = dataset_meta if dataset_meta is not None else getattr(config, "_runtime_dataset_meta", None)
        if meta is None or dataset_stats is None:
            raise ValueError(
                "`relative_action_joints` needs the training dataset (its statistics and episodes) when a "
                "policy is built from scratch; build it with LeRobot's `make_policy(cfg, ds_meta=...)`."
            )
        state_names = (meta.features.get(OBS_STATE) or {}).get("names")
        check_state_alignment(dims, config.action_feature_names, state_names)
        states, actions = read_episode_columns(meta.root, OBS_STATE, ACTION)
        mean, std = offset_statistics(
            states,
            actions,
            dims,
            config.chunk_size,
            config.relative_action_anchor,
            config.relative_action_centred,
        )
        if self.model.command_token is not None:
            self.model.command_token.set_statistics(*command_lead_statistics(states, actions, dims))
        codec.set_statistics(
            dataset_stats.get(ACTION),
            dataset_stats.get(OBS_STATE),
            config.normalization_mapping.get("ACTION", NormalizationMode.IDENTITY),
            config.normalization_mapping.get("STATE", NormalizationMode.IDENTITY),
            mean,
            std,
        )
        return codec

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """ACT's loss, on relative targets for the `relative_action_joints` dimensions, weighted by
        `action_loss_weights`.

        Anchored at the previous command, `batch[ACTION]` holds one more step than the chunk (the
        dataset's `action_delta_indices` start at -1): that first step is the anchor, padded (and replaced
        by the state) at an episode's first frame.
        """
        if self.config.uses_previous_action and ACTION in batch:
            batch = dict(batch, **split_previous_action(batch, self.config.chunk_size))
        if self.config.tactile_previous_frame:
            batch = split_observation_history(batch, self.config)
        previous = (batch.get(PREVIOUS_ACTION), batch.get(PREVIOUS_ACTION_VALID))
        if self.model.command_token is not None:
            batch = dict(batch, **{PREVIOUS_ACTION_LEAD: self._command_lead(batch[OBS_STATE], *previous)})
        if self.relative_actions is not None and ACTION in batch:
            anchor_at = previous if self.config.anchors_at_previous_action else (None, None)
            anchor = self.relative_actions.anchor(batch[OBS_STATE], *anchor_at)
            batch = dict(batch, **{ACTION: self.relative_actions.encode(batch[ACTION], anchor)})
        if self.loss_weights is None or ACTION not in batch:
            return super().forward(batch)
        with self._weighted_l1(batch) as weighted:
            return super().forward(weighted)

    @contextlib.contextmanager
    def _inference_convolutions(self) -> Iterator[None]:
        """While an eval-mode policy predicts on CPU: PyTorch's native convolution kernels instead of
        oneDNN's (`inference_native_convolutions`; the previous oneDNN setting is restored afterwards),
        and the trunks in bfloat16 (`inference_bfloat16_trunks`)."""
        if self.training or not self._on_cpu():
            yield
            return
        with bfloat16_trunks(self._bfloat16_trunks_usable()):
            if self.config.inference_native_convolutions:
                with onednn_enabled(False):
                    yield
            else:
                yield

    def _bfloat16_trunks_usable(self) -> bool:
        """`inference_bfloat16_trunks`, where the CPU has bfloat16 dot products (else float32, said once)."""
        if not self.config.inference_bfloat16_trunks:
            return False
        if not hasattr(self, "_bfloat16_usable"):
            self._bfloat16_usable = bfloat16_supported()
            if not self._bfloat16_usable:
                logger.warning(
                    "`inference_bfloat16_trunks=true`, but this CPU has no bfloat16 dot-product instructions "
                    "(AVX512-BF16 or AMX): the trunks stay float32."
                )
        return self._bfloat16_usable

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor]) -> Tensor:
        """ACT's chunk, converted back to absolute targets with this chunk's own anchor state (before ACT's
        action queue or temporal ensembler sees it)."""
        previous = (None, None)
        if self.config.uses_previous_action and self._previous_action is not None:
            previous = self._previous_action
        if self.config.tactile_previous_frame:
            batch = self._with_previous_tactile(batch)
        if self.model.command_token is not None:
            batch = dict(batch, **{PREVIOUS_ACTION_LEAD: self._command_lead(batch[OBS_STATE], *previous)})
        with self._inference_convolutions():
            actions = super().predict_action_chunk(batch)
        if self.relative_actions is not None:
            anchor_at = previous if self.config.anchors_at_previous_action else (None, None)
            anchor = self.relative_actions.anchor(batch[OBS_STATE], *anchor_at)
            actions = self.relative_actions.decode(actions, anchor)
        return actions

    def _command_lead(self, state_n: Tensor, previous_n: Tensor | None, valid: Tensor | None) -> Tensor:
        """(B, n) raw lead of the previous command over the state on the relative action joints; zero for
        the rows without a previous command (an episode's first step, or none given)."""
        codec = self.relative_actions
        return codec.anchor(state_n, previous_n, valid) - codec.anchor(state_n)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *args, **kwargs):
        """LeRobot's `from_pretrained`, building the model without downloading anything.

        ACT's ImageNet backbone, the raw tactile backbone's init weights and the pretrained encoder's Hub
        id are all skipped: every weight comes from the checkpoint's `model.safetensors`.
        """
        with _building_from_checkpoint():
            policy = super().from_pretrained(pretrained_name_or_path, *args, **kwargs)
        dataset_stats = kwargs.get("dataset_stats")
        if policy.relative_actions is not None and dataset_stats is not None:
            # Fine-tuning (`lerobot-train --policy.path=...`): LeRobot's `make_policy` passes the new dataset's
            # statistics, and `lerobot-train` re-normalises with them (its overrides of the normalizer
            # steps). The codec must undo that same normalisation, or every relative target is shifted by
            # the difference of the two datasets' means; the offsets' standardisation stays the model's.
            config = policy.config
            policy.relative_actions.set_normalisation(
                dataset_stats.get(ACTION),
                dataset_stats.get(OBS_STATE),
                config.normalization_mapping.get("ACTION", NormalizationMode.IDENTITY),
                config.normalization_mapping.get("STATE", NormalizationMode.IDENTITY),
            )
        return policy

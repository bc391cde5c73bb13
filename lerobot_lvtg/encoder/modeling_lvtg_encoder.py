"""The LVTG contrastive visuo-tactile encoder (paper: "Cross-Modal Representation and Policy Learning").

    v_i = g_v(f_v(I_i)) / ||g_v(f_v(I_i))||_2,        t_i = g_t([f_t(T_i); q_i]) / ||g_t([f_t(T_i); q_i])||_2

f_v and f_t are ResNet trunks initialised from the same weights; f_v is frozen (weights AND batch-norm
statistics: `train()` keeps it in eval mode), f_t is fine-tuned. Several tactile fingers share f_t and their
pooled features are fused (`tactile_fusion`) before the normalised joint state q is appended. The loss is the
symmetric InfoNCE of `loss.ClipLoss`; tau is learned as `logit_scale = log(1/tau)` like CLIP.

Inputs are float images in [0, 1], (B, 3, H, W), tactile ones already in the representation named by
`config.tactile_representation` (the enhanced image by default), and the raw joint state (B, D). The encoder
owns the input normalisation: image mean/std and state mean/std are buffers saved in `model.safetensors`.

```
 RGB I ──> [resize] ─> norm ─> f_v (frozen) ─> pool ─> std ─> g_v ─> L2 ─> v ─┐
                                                                               ├─> ClipLoss(v, t, 1/tau)
 T_left ─┐                                                                     │
 T_right ┴> [resize] ─> norm ─> f_t (shared) ─> pool ─> fuse ┐                 │
 q ─────────────────────────────────────> (q - mean) / std ──┴> g_t ─> L2 ─> t
```

`std` standardises each pooled f_v feature with fixed statistics of the training frames (buffers, set by
`lvtg-pretrain`): pooled features of a frozen trunk share a large common component (randomly initialised,
the offline default, frames of one scene have cosine similarity > 0.997 on the sim data), which a linear g_v
alone does not get past in thousands of steps. Fixed statistics keep v independent of the batch.
"""

import copy
import logging
import os
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
import torchvision
from huggingface_hub import ModelCard, PyTorchModelHubMixin, constants, hf_hub_download
from safetensors.torch import load_file, load_model
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.loss import ClipLoss
from lerobot_lvtg.utils.paths import require_safetensors_file

logger = logging.getLogger(__name__)

# Batch key under which `lvtg-pretrain` passes cached f_v features instead of RGB frames.
VISUAL_FEATURES_KEY = "lvtg.visual_features"
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
_BN_TYPES = (nn.BatchNorm2d, nn.SyncBatchNorm)


class ResNetTrunk(nn.Module):
    """A torchvision ResNet without its classifier: feature maps of layer4 and their global average."""

    def __init__(self, resnet: torchvision.models.ResNet):
        super().__init__()
        self.conv1, self.bn1, self.relu, self.maxpool = resnet.conv1, resnet.bn1, resnet.relu, resnet.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = (
            resnet.layer1,
            resnet.layer2,
            resnet.layer3,
            resnet.layer4,
        )
        self.out_channels = resnet.fc.in_features

    def feature_map(self, x: Tensor) -> Tensor:
        """(B, 3, H, W) normalised images -> (B, C, H/32, W/32)."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def forward(self, x: Tensor) -> Tensor:
        """(B, 3, H, W) -> (B, C) pooled features."""
        return torch.flatten(F.adaptive_avg_pool2d(self.feature_map(x), 1), 1)


def _fold(conv: nn.Conv2d, bn: nn.Module) -> nn.Conv2d:
    return fuse_conv_bn_eval(conv, bn) if isinstance(bn, _BN_TYPES) else conv


def fold_batch_norms_(trunk: ResNetTrunk) -> ResNetTrunk:
    """Fold every batch norm of `trunk` into the convolution before it, in place; for inference only. A
    folded trunk is left as it is.

    In eval mode a batch norm is a per-channel affine map, so conv -> BN equals one convolution with scaled
    weights and a bias (`torch.nn.utils.fusion.fuse_conv_bn_eval`): the same function up to float rounding,
    with one pass less over every activation (measured 1.07x on the encoder at batch 1 on a 2-core CPU).
    """
    trunk.eval().requires_grad_(False)
    trunk.conv1, trunk.bn1 = _fold(trunk.conv1, trunk.bn1), nn.Identity()
    for layer in (trunk.layer1, trunk.layer2, trunk.layer3, trunk.layer4):
        for block in layer:
            for i in (1, 2, 3):  # BasicBlock has conv1/bn1 and conv2/bn2, Bottleneck also conv3/bn3
                if hasattr(block, f"conv{i}"):
                    setattr(block, f"conv{i}", _fold(getattr(block, f"conv{i}"), getattr(block, f"bn{i}")))
                    setattr(block, f"bn{i}", nn.Identity())
            if block.downsample is not None and len(block.downsample) == 2:  # (conv, bn); 1 once folded
                block.downsample = nn.Sequential(_fold(block.downsample[0], block.downsample[1]))
    return trunk


def load_backbone_state_dict(spec: str) -> dict[str, Tensor]:
    """A torchvision ResNet state dict from a weights name or a local file, without its `fc.` entries.

    Args:
        spec: `"ResNet18_Weights.IMAGENET1K_V1"`-style torchvision weights name, or a path to a
            `.safetensors` / `.pth` / `.pt` file (the latter read with `weights_only=True`).

    Raises:
        FileNotFoundError: The path does not exist.
        RuntimeError: The torchvision weights are not cached and cannot be downloaded (offline).
    """
    path = Path(spec).expanduser()
    if path.suffix in (".safetensors", ".pth", ".pt", ".bin") or path.exists():
        if not path.is_file():
            raise FileNotFoundError(f"`pretrained_backbone_weights` file {path} does not exist.")
        if path.suffix == ".safetensors":
            state = load_file(str(require_safetensors_file(path, "`pretrained_backbone_weights`")))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(state, dict):
            raise ValueError(f"`pretrained_backbone_weights` file {path} does not hold a state dict.")
    else:
        try:
            weights = torchvision.models.get_weight(spec)
        except (ValueError, KeyError, AttributeError) as e:
            raise ValueError(
                f"`pretrained_backbone_weights` {spec!r} is neither a local file nor a torchvision weights name "
                "such as 'ResNet18_Weights.IMAGENET1K_V1'."
            ) from e
        try:
            state = weights.get_state_dict(progress=False, check_hash=True)
        except Exception as e:  # URLError offline, HTTP errors...
            raise RuntimeError(
                f"Could not load torchvision weights {spec!r} ({e}). Offline, place the file in "
                f"{torch.hub.get_dir()}/checkpoints/ or pass a local file, or use random initialisation "
                "(`pretrained_backbone_weights=None`)."
            ) from e
    return {k: v for k, v in state.items() if not k.startswith("fc.")}


def build_trunk(config: LVTGEncoderConfig, load_weights: bool) -> ResNetTrunk:
    """One ResNet trunk, with the configured initial weights when `load_weights`."""
    resnet = getattr(torchvision.models, config.backbone)(weights=None)
    trunk = ResNetTrunk(resnet)
    if load_weights and config.pretrained_backbone_weights is not None:
        state = load_backbone_state_dict(config.pretrained_backbone_weights)
        missing, unexpected = trunk.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise ValueError(
                f"`pretrained_backbone_weights` {config.pretrained_backbone_weights!r} does not match a "
                f"{config.backbone}: missing keys {missing[:5]}, unexpected keys {unexpected[:5]}."
            )
        logger.info(f"f_v and f_t initialised from {config.pretrained_backbone_weights}.")
    elif load_weights:
        logger.info(
            f"f_v and f_t use the same random initialisation ({config.backbone}, no pretrained weights)."
        )
    return trunk


def _model_card_text(encoder: "LVTGEncoder") -> str:
    info = encoder.model_card_info
    cfg = encoder.config
    lines = [
        "---",
        "library_name: lerobot_lvtg",
        "tags:\n- lerobot\n- lvtg\n- visuo-tactile\n- contrastive",
    ]
    if info.get("dataset_repo_id"):
        lines.append(f"datasets:\n- {info['dataset_repo_id']}")
    lines += [
        "---",
        "",
        "# LVTG visuo-tactile encoder",
        "",
        "CLIP-style encoder aligning an external RGB camera with the LVTG tactile fingers (stage 1 of the LVTG "
        "paper), trained with `lvtg-pretrain` from `lerobot_lvtg`. Load it with "
        "`LVTGEncoder.from_pretrained(path_or_repo_id)` or in `act_lvtg` with `tactile_mode=pretrained`.",
        "",
        "## Inputs",
        "",
        f"- RGB: `{cfg.visual_key}`",
        f"- tactile: {', '.join(f'`{k}`' for k in cfg.tactile_keys)} (representation: "
        f"`{cfg.tactile_representation}`, fusion: `{cfg.tactile_fusion}`)",
        f"- state: `{cfg.state_key}` ({cfg.state_dim} values)",
        f"- backbone: {cfg.backbone} (initialised from: {cfg.pretrained_backbone_weights or 'random'}), "
        f"embedding dim {cfg.embed_dim}",
        "",
        "## Training data",
        "",
        f"- dataset: `{info.get('dataset_repo_id', 'unknown')}`",
    ]
    for key in ("train_episodes", "val_episodes"):
        if key in info:
            lines.append(f"- {key.replace('_', ' ')}: {info[key]}")
    if info.get("training_config"):
        import json

        lines += [
            "",
            "## Training config",
            "",
            "```json",
            json.dumps(info["training_config"], indent=2),
            "```",
        ]
    if info.get("metrics"):
        import json

        lines += ["", "## Evaluation", "", "```json", json.dumps(info["metrics"], indent=2), "```"]
    return "\n".join(lines) + "\n"


class LVTGEncoder(
    nn.Module,
    PyTorchModelHubMixin,
    library_name="lerobot_lvtg",
    tags=["lerobot", "lvtg", "visuo-tactile"],
):
    """Contrastive visuo-tactile encoder; see the module docstring for the architecture.

    Args:
        config: The architecture and input contract (a dict is accepted, as read from `config.json`).
        load_backbone_weights: Load `config.pretrained_backbone_weights` into f_v/f_t. `from_pretrained`
            passes False: the checkpoint already holds the trained weights, so nothing is downloaded.
    """

    def __init__(self, config: LVTGEncoderConfig | None = None, load_backbone_weights: bool = True):
        super().__init__()
        if config is None:
            config = LVTGEncoderConfig()
        elif isinstance(config, dict):
            config = LVTGEncoderConfig.from_dict(config)
        self.config = config
        self._hub_mixin_config = config
        # Title, dataset, training config and metrics written to the model card by `save_pretrained`.
        self.model_card_info: dict[str, Any] = {}

        self.f_v = build_trunk(config, load_backbone_weights)
        # Same initialisation for both towers (paper), including for random init.
        self.f_t = copy.deepcopy(self.f_v)
        self.f_v.requires_grad_(False)
        c = self.f_v.out_channels
        self.visual_dim = c
        self.tactile_dim = c * len(config.tactile_keys) if config.tactile_fusion == "concat" else c
        self.g_v = nn.Linear(self.visual_dim, config.embed_dim)
        self.g_t = nn.Linear(self.tactile_dim + config.state_dim, config.embed_dim)
        self.logit_scale = nn.Parameter(torch.tensor(float(config.init_logit_scale)))
        self.loss_fn = ClipLoss()

        self.register_buffer("visual_mean", torch.tensor(IMAGENET_MEAN).view(3, 1, 1))
        self.register_buffer("visual_std", torch.tensor(IMAGENET_STD).view(3, 1, 1))
        self.register_buffer("tactile_mean", torch.tensor(IMAGENET_MEAN).view(3, 1, 1))
        self.register_buffer("tactile_std", torch.tensor(IMAGENET_STD).view(3, 1, 1))
        self.register_buffer("state_mean", torch.zeros(config.state_dim))
        self.register_buffer("state_std", torch.ones(config.state_dim))
        self.register_buffer("visual_feature_mean", torch.zeros(self.visual_dim))
        self.register_buffer("visual_feature_std", torch.ones(self.visual_dim))
        self.train()

    # ----------------------------------------------------------------------------------------- modes
    def train(self, mode: bool = True) -> "LVTGEncoder":
        """Set train/eval mode, but f_v always stays in eval mode so its batch-norm statistics never move
        (a frozen encoder whose normalisation drifts is not frozen); with `tactile_batchnorm="frozen"`,
        f_t's batch-norm layers stay in eval mode too."""
        super().train(mode)
        self.f_v.eval()
        if self.config.tactile_batchnorm == "frozen":
            for m in self.f_t.modules():
                if isinstance(m, _BN_TYPES):
                    m.eval()
        return self

    def folded_for_inference(self) -> "LVTGEncoder":
        """A frozen eval-mode copy whose f_v and f_t have their batch norms folded (`fold_batch_norms_`), for
        consumers that only run it forward; `self` and its state dict are left as they are."""
        folded = copy.deepcopy(self).eval().requires_grad_(False)
        fold_batch_norms_(folded.f_v)
        fold_batch_norms_(folded.f_t)
        return folded

    @property
    def temperature(self) -> float:
        """Current tau = 1 / exp(logit_scale)."""
        return float(torch.exp(-self.logit_scale.detach()))

    @torch.no_grad()
    def clamp_logit_scale_(self) -> None:
        """Clamp log(1/tau) into [min_logit_scale, max_logit_scale]; call after each optimiser step
        (OpenCLIP's `clamp_logit_scale`), so the clamp never zeroes the gradient inside the range."""
        self.logit_scale.clamp_(self.config.min_logit_scale, self.config.max_logit_scale)

    @torch.no_grad()
    def set_normalization(
        self,
        *,
        state_mean: Tensor | None = None,
        state_std: Tensor | None = None,
        tactile_mean: Tensor | None = None,
        tactile_std: Tensor | None = None,
        visual_mean: Tensor | None = None,
        visual_std: Tensor | None = None,
        visual_feature_mean: Tensor | None = None,
        visual_feature_std: Tensor | None = None,
    ) -> None:
        """Set the input statistics stored with the weights (state: (D,), images: (3,) per channel, pooled
        f_v features: (C_v,))."""
        for name, value in (
            ("state_mean", state_mean),
            ("state_std", state_std),
            ("tactile_mean", tactile_mean),
            ("tactile_std", tactile_std),
            ("visual_mean", visual_mean),
            ("visual_std", visual_std),
            ("visual_feature_mean", visual_feature_mean),
            ("visual_feature_std", visual_feature_std),
        ):
            if value is None:
                continue
            buf = getattr(self, name)
            value = torch.as_tensor(value, dtype=buf.dtype).reshape(-1)
            if value.numel() != buf.numel():
                raise ValueError(f"`{name}` must have {buf.numel()} values, got {value.numel()}.")
            if name.endswith("std"):
                value = value.clamp_min(1e-6)  # a constant channel/joint must not divide by zero
            buf.copy_(value.view_as(buf))

    # ------------------------------------------------------------------------------------ inputs
    def _check_image(self, key: str, x: Tensor) -> None:
        if not isinstance(x, Tensor) or x.ndim != 4 or x.shape[1] != 3:
            shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
            raise ValueError(f"`{key}` must be a float (B, 3, H, W) tensor in [0, 1]. Got {shape}.")
        expected = self.config.input_shapes.get(key)
        if expected is not None and list(x.shape[1:]) != list(expected):
            raise ValueError(
                f"`{key}` has shape (C, H, W) = {tuple(x.shape[1:])} but this encoder was trained on "
                f"{tuple(expected)}. Feed frames of the training size (or retrain with other sizes)."
            )

    def _prepare(self, x: Tensor, size: tuple[int, int] | None, mean: Tensor, std: Tensor) -> Tensor:
        x = x.to(dtype=mean.dtype)
        if size is not None and tuple(x.shape[-2:]) != tuple(size):
            x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
        return (x - mean) / std

    def _tactile_list(self, tactile: dict[str, Tensor]) -> list[Tensor]:
        missing = [k for k in self.config.tactile_keys if k not in tactile]
        if missing:
            raise KeyError(
                f"Tactile input(s) {missing} missing; the encoder needs {self.config.tactile_keys}."
            )
        xs = []
        for key in self.config.tactile_keys:
            self._check_image(key, tactile[key])
            xs.append(
                self._prepare(
                    tactile[key], self.config.tactile_image_size, self.tactile_mean, self.tactile_std
                )
            )
        batch = {x.shape[0] for x in xs}
        if len(batch) != 1:
            raise ValueError(f"Tactile inputs {self.config.tactile_keys} have different batch sizes {batch}.")
        return xs

    def normalize_state(self, state: Tensor) -> Tensor:
        """(B, D) raw joint state -> (B, D) standardised with the dataset statistics."""
        if state.ndim != 2 or state.shape[1] != self.config.state_dim:
            raise ValueError(
                f"`{self.config.state_key}` must be (B, {self.config.state_dim}). Got {tuple(state.shape)}."
            )
        return (state.to(self.state_mean.dtype) - self.state_mean) / self.state_std

    # ---------------------------------------------------------------------------------- features
    def visual_features(self, rgb: Tensor) -> Tensor:
        """Frozen f_v pooled features, (B, 3, H, W) in [0, 1] -> (B, C_v)."""
        self._check_image(self.config.visual_key, rgb)
        x = self._prepare(rgb, self.config.visual_image_size, self.visual_mean, self.visual_std)
        with torch.no_grad():
            return self.f_v(x)

    def _tactile_trunk(self, xs: list[Tensor], pooled: bool) -> list[Tensor]:
        fn = self.f_t if pooled else self.f_t.feature_map
        if len({tuple(x.shape) for x in xs}) == 1:  # one batched pass through the shared f_t
            return list(fn(torch.cat(xs, dim=0)).chunk(len(xs), dim=0))
        return [fn(x) for x in xs]

    def tactile_feature_maps(self, tactile: dict[str, Tensor]) -> dict[str, Tensor]:
        """Per-finger f_t layer4 maps, {key: (B, C, h, w)} (for token-based consumers)."""
        maps = self._tactile_trunk(self._tactile_list(tactile), pooled=False)
        return dict(zip(self.config.tactile_keys, maps, strict=True))

    def tactile_features(self, tactile: dict[str, Tensor]) -> Tensor:
        """Fused f_t features before g_t: (B, C_t), C_t = C * n_fingers (concat) or C (mean)."""
        feats = self._tactile_trunk(self._tactile_list(tactile), pooled=True)
        if self.config.tactile_fusion == "concat":
            return torch.cat(feats, dim=1)
        return torch.stack(feats, dim=0).mean(dim=0)

    # -------------------------------------------------------------------------------- embeddings
    def project_visual(self, features: Tensor) -> Tensor:
        """Standardisation, g_v and L2 normalisation of pooled f_v features (B, C_v) -> v (B, embed_dim)."""
        return F.normalize(self.g_v((features - self.visual_feature_mean) / self.visual_feature_std), dim=-1)

    def encode_visual(self, rgb: Tensor) -> Tensor:
        """v = g_v(f_v(I)) / ||.||, (B, embed_dim)."""
        return self.project_visual(self.visual_features(rgb))

    def encode_tactile(self, tactile: dict[str, Tensor], state: Tensor) -> Tensor:
        """t = g_t([f_t(T); q]) / ||.||, (B, embed_dim); `state` is the raw joint state (B, D)."""
        feats = self.tactile_features(tactile)
        q = self.normalize_state(state)
        if q.shape[0] != feats.shape[0]:
            raise ValueError(
                f"`{self.config.state_key}` batch {q.shape[0]} != tactile batch {feats.shape[0]}."
            )
        return F.normalize(self.g_t(torch.cat([feats, q], dim=1)), dim=-1)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Contrastive loss on a batch of paired rows.

        Args:
            batch: `config.visual_key` (B, 3, H, W) or `VISUAL_FEATURES_KEY` (B, C_v) cached f_v features,
                every `config.tactile_keys` entry (B, 3, H, W), and `config.state_key` (B, D).

        Returns:
            (loss, {"loss", "temperature", "logit_scale", "loss_v2t", "loss_t2v", "batch_acc_v2t"}).
        """
        if VISUAL_FEATURES_KEY in batch:
            v = self.project_visual(batch[VISUAL_FEATURES_KEY].to(self.g_v.weight.dtype))
        elif self.config.visual_key in batch:
            v = self.encode_visual(batch[self.config.visual_key])
        else:
            raise KeyError(
                f"Batch has neither `{self.config.visual_key}` nor cached `{VISUAL_FEATURES_KEY}`."
            )
        if self.config.state_key not in batch:
            raise KeyError(f"Batch has no `{self.config.state_key}` (the joint state q).")
        t = self.encode_tactile(batch, batch[self.config.state_key])
        loss, parts = self.loss_fn(v, t, self.logit_scale.exp())
        info = {"loss": loss.item(), "temperature": self.temperature, "logit_scale": self.logit_scale.item()}
        info.update({k: float(val) for k, val in parts.items()})
        return loss, info

    # --------------------------------------------------------------------------------------- hub
    def generate_model_card(self, *args, **kwargs) -> ModelCard:
        """Card with the dataset, the training config and the evaluation metrics (`model_card_info`)."""
        return ModelCard(_model_card_text(self))

    @classmethod
    def _from_pretrained(
        cls,
        *,
        model_id: str,
        revision: str | None,
        cache_dir: str | Path | None,
        force_download: bool,
        local_files_only: bool,
        token: str | bool | None,
        map_location: str = "cpu",
        strict: bool = True,
        **model_kwargs,
    ) -> "LVTGEncoder":
        """Build from `config.json` without loading backbone weights, then load `model.safetensors` (never a
        pickle, strict by default)."""
        config = model_kwargs.pop("config", None)
        if config is None:
            raise FileNotFoundError(f"No {constants.CONFIG_NAME} found for LVTG encoder {model_id!r}.")
        model_kwargs.pop("load_backbone_weights", None)
        model = cls(config=config, load_backbone_weights=False, **model_kwargs)
        if os.path.isdir(model_id):
            model_file = os.path.join(model_id, constants.SAFETENSORS_SINGLE_FILE)
            if not os.path.isfile(model_file):
                raise FileNotFoundError(f"{model_file} does not exist.")
        else:
            model_file = hf_hub_download(
                repo_id=model_id,
                filename=constants.SAFETENSORS_SINGLE_FILE,
                revision=revision,
                cache_dir=cache_dir,
                force_download=force_download,
                token=token,
                local_files_only=local_files_only,
            )
        require_safetensors_file(model_file, f"LVTG encoder {model_id}")
        load_model(model, model_file, strict=strict, device=map_location)
        model.eval()
        return model

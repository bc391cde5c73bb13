"""Configuration of the LVTG contrastive visuo-tactile encoder (stage 1 of the paper).

The config is a plain JSON-serialisable dataclass: `LVTGEncoder.save_pretrained` writes it as `config.json`
next to `model.safetensors`, and the policy (`act_lvtg` with `tactile_mode=pretrained`) reads it back to
know which keys, image sizes and tactile representation the encoder expects.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from lerobot.utils.constants import OBS_IMAGES, OBS_STATE

from lerobot_lvtg.constants import TACTILE_LEFT, TACTILE_RIGHT

RESNET_BACKBONES = ("resnet18", "resnet34", "resnet50")
TACTILE_FUSIONS = ("concat", "mean")
TACTILE_BATCHNORM_MODES = ("frozen", "batch")
TACTILE_REPRESENTATIONS = ("enhanced", "as_stored")


@dataclass
class LVTGEncoderConfig:
    """Architecture and input contract of `LVTGEncoder`.

    Args:
        visual_key: Dataset key of the external RGB camera fed to f_v.
        tactile_keys: Dataset keys of the tactile fingers fed to the shared f_t, in fusion order.
        state_key: Dataset key of the joint state q concatenated with f_t's features before g_t.
        state_dim: Length of q.
        embed_dim: Dimension of the shared embedding space (paper: 256).
        backbone: torchvision ResNet variant used for both f_v and f_t (paper: resnet18).
        pretrained_backbone_weights: Common initialisation of f_v and f_t: a torchvision weights name
            (`"ResNet18_Weights.IMAGENET1K_V1"`, needs the file in the torch hub cache when offline), a local
            `.safetensors` or `.pth` file holding a torchvision ResNet state dict (read with
            `weights_only=True`), or None for random initialisation (f_t is then a copy of f_v, so both still
            start from the same weights). Only used when building a new model, never when loading one.
        tactile_fusion: How the per-finger f_t features are fused before g_t: "concat" (default: keeps the
            identity of each finger, so a contact on the left and on the right stay distinguishable) or
            "mean" (order-invariant, same size for any number of fingers).
        tactile_batchnorm: "frozen" (default) keeps f_t's batch-norm statistics fixed while its weights are
            fine-tuned, as LeRobot's ACT does with FrozenBatchNorm2d: embeddings then do not depend on the
            batch, training and inference agree, and data-parallel training is exactly the single-process
            computation. "batch" updates them from each (per-process) batch.
        visual_image_size: (height, width) RGB frames are resized to before f_v; None keeps the input size.
        tactile_image_size: (height, width) tactile frames are resized to before f_t; None keeps it.
        input_shapes: (C, H, W) of every image key as stored in the training dataset, filled in by
            `lvtg-pretrain`; inputs of another size are rejected with an error naming the key.
        tactile_representation: What the tactile inputs must be: "enhanced" (the paper's
            Concat(I_dark, I_bright, I'_ref) image, computed from the dataset's calibrations) or
            "as_stored" (the frames as the dataset stores them, when it has no calibration).
        tactile_calibration_hashes: Content hash of each calibration used for the enhancement, per
            tactile key, so that a consumer can check it enhances with the same reference.
        init_logit_scale: Initial log(1/tau); CLIP's log(1/0.07).
        max_logit_scale: Upper clamp of log(1/tau) (CLIP: log(100), i.e. tau >= 0.01).
        min_logit_scale: Lower clamp of log(1/tau) (0, i.e. tau <= 1).
    """

    # Inputs.
    visual_key: str = f"{OBS_IMAGES}.front"
    tactile_keys: list[str] = field(
        default_factory=lambda: [f"{OBS_IMAGES}.{TACTILE_LEFT}", f"{OBS_IMAGES}.{TACTILE_RIGHT}"]
    )
    state_key: str = OBS_STATE
    state_dim: int = 7
    # Architecture.
    embed_dim: int = 256
    backbone: str = "resnet18"
    pretrained_backbone_weights: str | None = None
    tactile_fusion: str = "concat"
    tactile_batchnorm: str = "frozen"
    # Input geometry.
    visual_image_size: tuple[int, int] | None = None
    tactile_image_size: tuple[int, int] | None = None
    input_shapes: dict[str, list[int]] = field(default_factory=dict)
    # Tactile representation the encoder was trained on.
    tactile_representation: str = "enhanced"
    tactile_calibration_hashes: dict[str, str] = field(default_factory=dict)
    # Temperature, stored as log(1/tau) like CLIP's logit_scale.
    init_logit_scale: float = math.log(1 / 0.07)
    max_logit_scale: float = math.log(100.0)
    min_logit_scale: float = 0.0

    def __post_init__(self) -> None:
        if self.backbone not in RESNET_BACKBONES:
            raise ValueError(f"`backbone` must be one of {RESNET_BACKBONES}. Got {self.backbone!r}.")
        if self.tactile_fusion not in TACTILE_FUSIONS:
            raise ValueError(
                f"`tactile_fusion` must be one of {TACTILE_FUSIONS}. Got {self.tactile_fusion!r}."
            )
        if self.tactile_batchnorm not in TACTILE_BATCHNORM_MODES:
            raise ValueError(
                f"`tactile_batchnorm` must be one of {TACTILE_BATCHNORM_MODES}. Got {self.tactile_batchnorm!r}."
            )
        if self.tactile_representation not in TACTILE_REPRESENTATIONS:
            raise ValueError(
                f"`tactile_representation` must be one of {TACTILE_REPRESENTATIONS}. "
                f"Got {self.tactile_representation!r}."
            )
        if isinstance(self.tactile_keys, str):
            self.tactile_keys = [self.tactile_keys]
        self.tactile_keys = list(self.tactile_keys)
        if not self.tactile_keys:
            raise ValueError("`tactile_keys` must name at least one tactile image key.")
        if len(set(self.tactile_keys)) != len(self.tactile_keys):
            raise ValueError(f"`tactile_keys` contains duplicates: {self.tactile_keys}.")
        if self.visual_key in self.tactile_keys:
            raise ValueError(f"`visual_key` {self.visual_key!r} is also listed in `tactile_keys`.")
        if self.embed_dim <= 0 or self.state_dim < 0:
            raise ValueError(
                f"`embed_dim` must be > 0 and `state_dim` >= 0. Got {self.embed_dim}, {self.state_dim}."
            )
        for name in ("visual_image_size", "tactile_image_size"):
            size = getattr(self, name)
            if size is not None:
                if len(size) != 2 or min(size) < 16:
                    raise ValueError(f"`{name}` must be (height, width) with both >= 16. Got {size}.")
                setattr(self, name, (int(size[0]), int(size[1])))
        self.input_shapes = {k: [int(s) for s in v] for k, v in self.input_shapes.items()}
        if not self.min_logit_scale <= self.init_logit_scale <= self.max_logit_scale:
            raise ValueError(
                f"`init_logit_scale` {self.init_logit_scale} must lie in "
                f"[`min_logit_scale`, `max_logit_scale`] = [{self.min_logit_scale}, {self.max_logit_scale}]."
            )

    @property
    def image_keys(self) -> list[str]:
        """All image keys the encoder reads, RGB first."""
        return [self.visual_key, *self.tactile_keys]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        d = asdict(self)
        for name in ("visual_image_size", "tactile_image_size"):
            if d[name] is not None:
                d[name] = list(d[name])
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LVTGEncoderConfig:
        """Inverse of `to_dict`; unknown keys raise, naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"Unknown LVTGEncoderConfig field(s) {unknown}; known fields: {sorted(known)}.")
        return cls(**data)

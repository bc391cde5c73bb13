"""Configuration of `act_lvtg`: LeRobot's ACT with a tactile branch (stage 2 of the LVTG paper).

The new fields are the tactile branch's (`tactile_*`), the image-size check, the state-relative action
targets, the fused optimiser switch and the weight average; every other field is `ACTConfig`'s
(`lerobot/policies/act/configuration_act.py`) and means exactly what it means there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import FeatureType, PreTrainedConfig
from lerobot.configs.types import PolicyFeature
from lerobot.optim.optimizers import AdamWConfig, OptimizerConfig
from lerobot.policies.act.configuration_act import ACTConfig

from lerobot_lvtg.constants import TACTILE_ENHANCE_MODES, TACTILE_IMAGE_PREFIX

TACTILE_MODES = ("none", "raw", "pretrained")
TACTILE_TOKEN_MODES = ("pooled", "feature_map")
TACTILE_DIAGNOSTICS = ("none", "zero", "shuffle")
RELATIVE_ACTION_ANCHORS = ("state", "previous_action")
INT8_ENCODER_TRUNKS = ("off", "tactile", "all")


@OptimizerConfig.register_subclass("adamw_fused")
@dataclass
class FusedAdamWConfig(AdamWConfig):
    """LeRobot's `AdamWConfig` with PyTorch's fused AdamW kernel (`torch.optim.AdamW(fused=True)`).

    Same update rule; on CPU, PyTorch otherwise loops over the parameters one tensor at a time, which costs
    about a quarter of a small ACT's training step on 2 cores (see `benchmarks/bench_training.py`).
    """

    fused: bool = True


@PreTrainedConfig.register_subclass("act_lvtg")
@dataclass
class ACTLVTGConfig(ACTConfig):
    """ACT with a tactile branch. See `ACTConfig` for the inherited fields.

    Tactile image keys never go through ACT's shared RGB backbone: `image_features` excludes them, so ACT
    builds its backbone and camera tokens for the RGB cameras only, and the tactile branch adds its own
    tokens to the transformer encoder (see `modeling_act_lvtg.py` for the token layout).

    Args:
        tactile_mode: "none" (vision-only ACT, numerically identical to LeRobot's `act` on the same
            cameras), "raw" (tactile images through a ResNet tactile backbone trained with the policy, the
            paper's "+Tactile, no pretraining") or "pretrained" (the frozen contrastive LVTG encoder, the
            paper's "+Pretraining").
        tactile_keys: Feature keys of the tactile image streams. None: every input whose key starts with
            `tactile_key_prefix`. Each must be a (3, H, W) image; sizes may differ from the RGB cameras and
            from each other.
        tactile_key_prefix: Prefix that marks a tactile stream when `tactile_keys` is None.
        tactile_tokens: "pooled" (one token per tactile stream in "raw" mode; one tactile-embedding token
            plus one visual-embedding token in "pretrained" mode, as the paper's z = [v; t; q]) or
            "feature_map" (adds the h*w layer-4 feature-map cells of every tactile stream as tokens, like
            ACT's camera tokens).
        tactile_backbone: torchvision ResNet of the "raw" tactile branch.
        tactile_previous_frame: "raw" mode: each finger's backbone also sees how its frame changed since
            the previous control step (frame_t - frame_{t-1}, three more input channels), so the rate at
            which the gel's contact grows, i.e. how fast force builds while the jaws close, is in one
            observation. Training reads two frames per sample (`observation_delta_indices` = [-1, 0]; an
            episode's first frame is its own predecessor), and `select_action` remembers the frame it saw
            last until `reset()`. False (default, the paper's): the current frame only.
        tactile_shared_backbone: One tactile backbone for all fingers ("raw" mode; the fingers are the same
            sensor), else one per tactile key.
        tactile_pretrained_backbone_weights: torchvision weights of the "raw" tactile backbone (e.g.
            "ResNet18_Weights.IMAGENET1K_V1"); None (default, offline-safe) starts from random weights.
        tactile_encoder_path: Local directory or Hub id of a pretrained `LVTGEncoder` (from
            `lvtg-pretrain`); required in "pretrained" mode. Read only when a policy is built from scratch.
        tactile_encoder_config: The encoder's own config, recorded when the encoder is first loaded so that a
            checkpoint rebuilds the encoder (whose weights are in the policy's `model.safetensors`) without
            fetching `tactile_encoder_path` again. Filled in automatically; leave it unset.
        tactile_embed_dim: Expected embedding size of the pretrained encoder; None accepts the encoder's.
        tactile_use_visual_embedding: "pretrained" mode: also feed the frozen visual embedding v as a token
            (Algorithm 1, z = concat(v, t, q)); ACT's own RGB tokens are kept either way.
        tactile_cache_features: "pretrained" mode: cache the frozen encoder's embeddings per dataset frame
            (keyed by the batch's `index`) during training, so each frame is encoded once. Only valid
            without image augmentation (cached embeddings are of the first view of a frame).
        tactile_encoder_finetune: "pretrained" mode: train the encoder's tactile tower (f_t and g_t) with the
            policy, at `optimizer_lr`, its batch-norm statistics kept fixed; f_v and g_v stay frozen. Off by
            default (the paper freezes the encoder). Not with `tactile_cache_features` (t changes every step).
        tactile_enhance: Whether the preprocessor applies the contact enhancement (`lvtg_tactile_enhance`)
            to the tactile streams. "auto": when the dataset carries LVTG calibrations for them (datasets of
            rectified frames do); "always": required; "never": off (e.g. the dataset already holds enhanced
            frames). The step is saved with the checkpoint, so inference re-applies it.
        tactile_calibration_root: A dataset root whose `meta/lvtg_calibration/` holds the calibrations to
            use; None: the training dataset's own root.
        tactile_diagnostic: Evaluation-time modality diagnostic, applied only when the model is in eval mode
            (select_action, validation): "zero" replaces the tactile tokens' content by zeros, "shuffle"
            permutes the tactile tokens across the batch; "none" (default) leaves them. Compare the action error or
            success rate with and without to measure how much the policy relies on touch.
        input_image_size: (height, width) that every camera, RGB and tactile, must have, e.g. [480, 640] for
            the paper's configs; None accepts any size.
        inference_channels_last: In eval mode on CPU, the convolution weights (ACT's backbone, the tactile
            backbones, the frozen encoder) are held channels-last, which PyTorch's CPU convolutions run
            faster at batch 1 (`benchmarks/bench_policy.py`); training and the saved weights keep PyTorch's
            default layout. The same function up to float rounding.
        inference_native_convolutions: While the policy predicts on CPU in eval mode, its convolutions run on
            PyTorch's native kernels instead of oneDNN's (`torch.backends.mkldnn` is switched off for the
            call and restored after; the switch is process-wide, so other threads' convolutions take the
            native kernels meanwhile). At batch 1 and small images (96x128 RGB, 48x64 tactile) oneDNN's
            per-call set-up costs more than it saves (`benchmarks/bench_policy.py`). The same function up to
            float rounding.
        inference_bfloat16_trunks: While the policy predicts on CPU in eval mode, its convolutional trunks
            (ACT's RGB backbone, the raw tactile trunks, the frozen encoder's f_v and f_t) compute in
            bfloat16 through oneDNN, everything after them in float32 (`bfloat16_trunks.py`). Only on a CPU
            with bfloat16 dot products (AVX512-BF16 or AMX; elsewhere it stays float32, with a warning).
            Not the same function: a trunk's features move by up to about 1 % of their range, the actions
            by about 0.002 dataset standard deviations (`benchmarks/bench_policy.py`). False (default).
        inference_int8_encoder: Which of the frozen encoder's trunks run int8 while the policy predicts on
            CPU in eval mode ("pretrained" mode): "off" (default), "tactile" (f_t) or "all" (f_t and f_v).
            Static quantisation (`lerobot_lvtg/encoder/int8_trunks.py`) with each activation's range
            recorded while the policy trains (buffers saved with the weights; a checkpoint trained without
            them stays float32, with a warning). Not the same function: on the simulated pour data the
            tactile embedding t keeps a cosine of 0.998 to its float32 value and the visual v 0.94 (median;
            7-bit activations, a CPU without VNNI), against 0.996 between v of consecutive frames.
        relative_action_joints: Action dimensions, by name (a name that equals or contains an entry, case
            insensitive, e.g. ["gripper"]), predicted as offsets from the state at the chunk's start and
            standardised per chunk step; the policy converts them back, so the robot still receives
            absolute targets. Empty (default, the paper's): every target absolute. Action dimension i is
            taken relative to state dimension i. See `relative_actions.py`.
        relative_action_centred: How each chunk step's offsets are standardised: about their dataset mean,
            (offset - mean[k]) / std[k] (True, default), or about zero, offset / rms[k] (False). Centred, a
            network output of zero is the dataset's mean motion at that step (on the simulated fragile
            grasp the gripper closes 0.14 mm per step on average), so an output shrunk toward zero keeps
            moving where the demonstrations hold; about zero, a zero output is a hold.
        relative_action_anchor: What `relative_action_joints` are offsets from: "state" (default), the
            state at the chunk's start, or "previous_action", the action commanded one control step before
            (the state at an episode's first step). With "previous_action" the dataset also yields each
            frame's previous action (`action_delta_indices` starts at -1), and the policy remembers what
            its `select_action` returned since the last `reset()`; `predict_action_chunk` called on its own
            anchors at the state unless `set_previous_action` was given one.
        previous_action_token: Give the transformer encoder one more token: how far the previous command
            leads the measured state on the `relative_action_joints`, action[t - 1] - state[t] (zero at an
            episode's first step), standardised by its dataset statistics. Anchored at the previous
            command, the network predicts offsets from a command it never sees; while a grip squeezes, that
            lead is the squeeze depth. The dataset then yields each frame's previous action as with the
            "previous_action" anchor, and `select_action` remembers its own. False (default, ACT's): no
            such token.
        reactive_action_joints: Action dimensions, by name as in `relative_action_joints`, that temporal
            ensembling leaves out: they take the newest chunk's first action, predicted from the latest
            observation, while the others stay averaged over the overlapping chunks. Averaging a decision
            that touch drives with the predictions of chunks made before the contact delays it by about half
            the chunk (on the simulated fragile grasp, the grip keeps closing after the force target).
            Needs `temporal_ensemble_coeff`. Empty (default, ACT's): every dimension ensembled.
        action_loss_weights: Weights of ACT's L1 loss per action dimension, by name as in
            `relative_action_joints` (e.g. {"gripper": 4.0}); unnamed dimensions weigh 1. Empty (default,
            ACT's): an unweighted mean.
        action_feature_names: Names of the action dimensions, filled in from the dataset by LeRobot's
            `make_policy`; leave it unset.
        optimizer_fused: The training preset's AdamW uses PyTorch's fused kernel (`FusedAdamWConfig`);
            false: LeRobot's `AdamWConfig`, exactly `act`'s optimiser.
        ema_decay: Keep an exponential moving average of the trainable weights (and of the batch norms'
            running statistics, which follow them), updated after every optimiser step (`policy.update()`,
            which `lerobot-train` calls), with this ceiling on its decay (warm-up: `ema_warmup_power`);
            the policy predicts with the average in eval mode,
            and trains its own weights in train mode. Both are saved in `model.safetensors`. None (default,
            ACT's and the paper's): no average, the policy predicts with the weights of the last step.
        ema_warmup_power: How fast the average's window widens: the decay at update n is
            min(ema_decay, 1 - (1 + n)^(-power)), a window of about (1 + n)^power steps. After 3,000 steps,
            0.75 (default) gives the last ~270 steps half the weight, 0.9 (with `ema_decay=0.9995`) the last
            ~800; 1.0 is the plain mean of every step so far until `ema_decay` caps it.
    """

    # Tactile branch.
    tactile_mode: str = "none"
    tactile_keys: list[str] | None = None
    tactile_key_prefix: str = TACTILE_IMAGE_PREFIX
    tactile_tokens: str = "pooled"
    # "raw" mode backbone.
    tactile_backbone: str = "resnet18"
    tactile_previous_frame: bool = False
    tactile_shared_backbone: bool = True
    tactile_pretrained_backbone_weights: str | None = None
    # "pretrained" mode encoder.
    tactile_encoder_path: str | None = None
    tactile_encoder_config: dict[str, Any] | None = None
    tactile_embed_dim: int | None = None
    tactile_use_visual_embedding: bool = True
    tactile_cache_features: bool = False
    tactile_encoder_finetune: bool = False
    # Preprocessing.
    tactile_enhance: str = "auto"
    tactile_calibration_root: str | None = None
    # Evaluation.
    tactile_diagnostic: str = "none"
    input_image_size: list[int] | None = None
    inference_channels_last: bool = True
    inference_native_convolutions: bool = True
    inference_bfloat16_trunks: bool = False
    inference_int8_encoder: str = "off"
    # Action targets.
    relative_action_joints: list[str] = field(default_factory=list)
    relative_action_anchor: str = "state"
    relative_action_centred: bool = True
    previous_action_token: bool = False
    reactive_action_joints: list[str] = field(default_factory=list)
    action_loss_weights: dict[str, float] = field(default_factory=dict)
    action_feature_names: list[str] | None = None
    # Training.
    optimizer_fused: bool = True
    ema_decay: float | None = None
    ema_warmup_power: float = 0.75

    def __post_init__(self):
        super().__post_init__()
        for name, value, choices in (
            ("tactile_mode", self.tactile_mode, TACTILE_MODES),
            ("tactile_tokens", self.tactile_tokens, TACTILE_TOKEN_MODES),
            ("tactile_enhance", self.tactile_enhance, TACTILE_ENHANCE_MODES),
            ("tactile_diagnostic", self.tactile_diagnostic, TACTILE_DIAGNOSTICS),
            ("relative_action_anchor", self.relative_action_anchor, RELATIVE_ACTION_ANCHORS),
            ("inference_int8_encoder", self.inference_int8_encoder, INT8_ENCODER_TRUNKS),
        ):
            if value not in choices:
                raise ValueError(f"`{name}` must be one of {list(choices)}. Got {value!r}.")
        if not self.tactile_backbone.startswith("resnet"):
            raise ValueError(
                f"`tactile_backbone` must be one of the ResNet variants. Got {self.tactile_backbone!r}."
            )
        if self.tactile_keys is not None and len(set(self.tactile_keys)) != len(self.tactile_keys):
            raise ValueError(f"`tactile_keys` has duplicates: {self.tactile_keys}.")
        if self.tactile_encoder_finetune and self.tactile_mode != "pretrained":
            raise ValueError("`tactile_encoder_finetune=true` needs `tactile_mode='pretrained'`.")
        if self.tactile_previous_frame and self.tactile_mode != "raw":
            raise ValueError(
                '`tactile_previous_frame=true` widens the "raw" tactile backbone\'s input: it needs '
                f"`tactile_mode='raw'`, got {self.tactile_mode!r}."
            )
        if self.inference_int8_encoder != "off" and self.tactile_mode != "pretrained":
            raise ValueError(
                f"`inference_int8_encoder={self.inference_int8_encoder!r}` quantises the frozen LVTG encoder, "
                f"which only `tactile_mode='pretrained'` has; got {self.tactile_mode!r}."
            )
        if self.inference_int8_encoder != "off" and self.tactile_encoder_finetune:
            raise ValueError(
                "`inference_int8_encoder` quantises f_t with activation ranges recorded while it was frozen; "
                "`tactile_encoder_finetune=true` trains f_t: set `inference_int8_encoder='off'`."
            )
        if self.tactile_encoder_finetune and self.tactile_cache_features:
            raise ValueError(
                "`tactile_encoder_finetune=true` trains f_t, so its embeddings cannot be cached: set "
                "`tactile_cache_features=false`."
            )
        if self.relative_action_anchor != "state" and not self.relative_action_joints:
            raise ValueError(
                f"`relative_action_anchor={self.relative_action_anchor!r}` anchors the "
                '`relative_action_joints`, which are empty: name them (e.g. ["gripper"]) or leave the anchor.'
            )
        if not self.relative_action_centred and not self.relative_action_joints:
            raise ValueError(
                "`relative_action_centred=false` standardises the `relative_action_joints`' offsets, which "
                'are empty: name them (e.g. ["gripper"]) or leave it true.'
            )
        if self.previous_action_token and not self.relative_action_joints:
            raise ValueError(
                "`previous_action_token=true` encodes the previous command on the `relative_action_joints`, "
                'which are empty: name them (e.g. ["gripper"]).'
            )
        if self.ema_decay is not None and not 0.0 < self.ema_decay < 1.0:
            raise ValueError(
                f"`ema_decay` must lie strictly between 0 and 1 (or be null). Got {self.ema_decay}."
            )
        if not 0.0 < self.ema_warmup_power <= 1.0:
            raise ValueError(f"`ema_warmup_power` must lie in (0, 1]. Got {self.ema_warmup_power}.")
        if self.input_image_size is not None and len(self.input_image_size) != 2:
            raise ValueError(f"`input_image_size` must be [height, width]. Got {self.input_image_size}.")

    def get_optimizer_preset(self) -> AdamWConfig:
        """ACT's AdamW preset (same learning rate and weight decay), with the fused kernel by default."""
        if not self.optimizer_fused:
            return super().get_optimizer_preset()
        return FusedAdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    @property
    def anchors_at_previous_action(self) -> bool:
        return self.relative_action_anchor == "previous_action" and bool(self.relative_action_joints)

    @property
    def uses_previous_action(self) -> bool:
        """Whether the policy reads the previous command: as the anchor, or as an encoder token."""
        return self.anchors_at_previous_action or self.previous_action_token

    @property
    def action_delta_indices(self) -> list:
        """ACT's chunk, preceded by the previous frame's action when the policy reads it."""
        chunk = super().action_delta_indices
        return [-1, *chunk] if self.uses_previous_action else chunk

    @property
    def observation_delta_indices(self) -> list | None:
        """ACT's (the current frame only), or the previous and current frames with `tactile_previous_frame`.

        LeRobot applies these to every observation key; the policy keeps the previous frame of the tactile
        keys and the current one of the others (`split_observation_history`)."""
        return [-1, 0] if self.tactile_previous_frame else super().observation_delta_indices

    @property
    def tactile_features(self) -> dict[str, PolicyFeature]:
        """The tactile image inputs, in a fixed order (the configured one, else the input order)."""
        inputs = self.input_features or {}
        if self.tactile_keys is not None:
            return {key: inputs[key] for key in self.tactile_keys if key in inputs}
        return {key: ft for key, ft in inputs.items() if key.startswith(self.tactile_key_prefix)}

    @property
    def image_features(self) -> dict[str, PolicyFeature]:
        """RGB cameras only: the inputs that go through ACT's shared backbone."""
        tactile = set(self.tactile_keys or ()) | set(self.tactile_features)
        return {key: ft for key, ft in super().image_features.items() if key not in tactile}

    def validate_features(self) -> None:
        """Check the tactile streams against the dataset's features; errors name the key."""
        # Checked here rather than in __post_init__: on the command line draccus replaces __post_init__
        # errors by a generic "Couldn't instantiate class" message.
        if self.tactile_mode == "pretrained" and not (
            self.tactile_encoder_path or self.tactile_encoder_config
        ):
            raise ValueError(
                "`tactile_encoder_path` is required when `tactile_mode='pretrained'`: pass the directory or Hub "
                "id of an encoder trained with `lvtg-pretrain`, e.g. --policy.tactile_encoder_path=outputs/encoder."
            )
        inputs = self.input_features or {}
        image_keys = sorted(k for k, ft in inputs.items() if ft.type is FeatureType.VISUAL)
        for key in self.tactile_keys or ():
            if key not in inputs:
                raise ValueError(
                    f"Tactile key {key!r} is configured in `tactile_keys` but absent from the dataset's "
                    f"features. Image features present: {image_keys}."
                )
        for key, ft in self.tactile_features.items():
            if ft.type is not FeatureType.VISUAL or len(ft.shape) != 3 or ft.shape[0] != 3:
                raise ValueError(
                    f"Tactile key {key!r} must be a 3-channel image feature (3, H, W); got a {ft.type.value} "
                    f"feature of shape {tuple(ft.shape)}. Vector tactile signals are not supported by "
                    "`act_lvtg`; set `tactile_keys` to the tactile image streams."
                )
        if self.tactile_mode != "none" and not self.tactile_features:
            raise ValueError(
                f"`tactile_mode={self.tactile_mode!r}` needs at least one tactile image key, but no input "
                f"starts with {self.tactile_key_prefix!r} (set `tactile_keys`). Image features present: "
                f"{image_keys}."
            )
        if not self.image_features and not self.env_state_feature:
            raise ValueError(
                "`act_lvtg` needs at least one RGB camera (an image key that is not tactile) or the "
                f"environment state among the inputs. Image features present: {image_keys}; tactile: "
                f"{sorted(self.tactile_features)}."
            )
        if self.input_image_size is not None:
            expected = tuple(self.input_image_size)
            for key in image_keys:
                if tuple(inputs[key].shape[1:]) != expected:
                    raise ValueError(
                        f"Image key {key!r} has size {tuple(inputs[key].shape[1:])} (height, width) but "
                        f"`input_image_size` is {list(expected)}."
                    )

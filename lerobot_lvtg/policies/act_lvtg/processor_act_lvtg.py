"""Pre/post-processing pipelines of `act_lvtg`, built from LeRobot's default policy steps.

Preprocessor: rename -> batch -> [lvtg_tactile_frame_check] -> device -> [lvtg_tactile_enhance]
-> [lvtg_keep_raw_inputs] -> normalize.
Postprocessor: unnormalize -> cpu (ACT's).

* Tactile keys are left out of the normaliser (`normalize_observation_keys`): LeRobot's
  `--dataset.use_imagenet_stats=true` (the default) overwrites every camera's stats with ImageNet RGB ones
  (`lerobot.datasets.factory.make_dataset`), and dataset stats of rectified frames do not describe enhanced
  ones anyway. The tactile branch normalises its own inputs instead (the "raw" backbone with accumulated
  statistics of its stream, the LVTG encoder with the mean/std saved in its checkpoint). The key set is
  saved in the step's config, so `--policy.path` fine-tuning (which overrides the normaliser's features and
  stats, `lerobot.scripts.lerobot_train.train`) keeps it.
* The enhancement step is added when the dataset carries LVTG calibrations for its tactile streams. The
  factory only receives the config and the stats, so the calibration is found through the dataset root:
  `tactile_calibration_root` if set, else the dataset that `make_policy` recorded on the config
  (`cfg._runtime_dataset_meta`, set by `lerobot.policies.factory.make_policy`), read with
  `lerobot_lvtg.datasets.tactile_calibration.load_dataset_calibrations`. From then on the step's
  `state_dict()` carries the calibration inside the checkpoint, so inference needs no dataset.
* `lvtg_tactile_frame_check` (`lerobot_lvtg.tactile.frame_check`) records the size and representation of the
  training frames and refuses a robot whose tactile frames differ, before the policy runs.
* In "pretrained" mode `lvtg_keep_raw_inputs` keeps un-normalised copies of the encoder's RGB image and
  state (the encoder owns its normalisation; ACT's backbone needs the normalised ones).
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from lerobot.utils.constants import OBS_STATE

from lerobot_lvtg.constants import camera_name
from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
from lerobot_lvtg.policies.act_lvtg.steps_act_lvtg import KeepRawInputsStep


def _calibration_root(config: ACTLVTGConfig, dataset_meta: Any | None) -> Path | None:
    if config.tactile_calibration_root is not None:
        return Path(config.tactile_calibration_root)
    meta = dataset_meta if dataset_meta is not None else getattr(config, "_runtime_dataset_meta", None)
    root = getattr(meta, "root", None)
    return Path(root) if root is not None else None


def make_tactile_enhance_step(config: ACTLVTGConfig, dataset_meta: Any | None = None):
    """The `lvtg_tactile_enhance` step for the policy's tactile keys, or None (see the module docstring).

    Raises:
        ValueError: `tactile_enhance="always"` without calibrations, or calibrations for only some tactile keys
            (the message names the keys without one).
    """
    tactile_keys = list(config.tactile_features)
    if config.tactile_mode == "none" or not tactile_keys:
        return None
    # A pretrained encoder fixes the representation it was trained on ("enhanced" or "as_stored").
    encoder_cfg = config.tactile_encoder_config if config.tactile_mode == "pretrained" else None
    representation = (encoder_cfg or {}).get("tactile_representation")
    mode = config.tactile_enhance
    if representation == "as_stored":
        mode = "never"
    elif representation == "enhanced" and mode != "never":
        mode = "always"
    from lerobot_lvtg.datasets.tactile_enhancement import resolve_tactile_enhancement

    root = _calibration_root(config, dataset_meta)
    try:
        resolved = resolve_tactile_enhancement(root, tactile_keys, mode)
    except ValueError as e:
        if representation == "enhanced":
            raise ValueError(f"{e} (the pretrained encoder was trained on enhanced frames)") from e
        raise
    for key, expected in ((encoder_cfg or {}).get("tactile_calibration_hashes") or {}).items():
        actual = resolved.hashes.get(key)
        if actual is not None and actual != expected:
            raise ValueError(
                f"The calibration of tactile key {key!r} differs from the one the pretrained encoder was "
                f"trained with (content hash {actual[:12]} != {expected[:12]}): the enhanced frames would not "
                "match the encoder's."
            )
    return resolved.step()


def make_tactile_frame_check_step(config: ACTLVTGConfig, dataset_meta: Any | None = None):
    """The `lvtg_tactile_frame_check` step for the policy's tactile keys, or None when touch is unused.

    The representation of each key's training frames is the one the dataset records
    (`stored_representations`), else "rectified" when it stores the camera's calibration (as for the
    enhancement step), else unknown (sizes are checked only).
    """
    tactile = config.tactile_features
    if config.tactile_mode == "none" or not tactile:
        return None
    from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations
    from lerobot_lvtg.tactile.calibration import CalibrationError
    from lerobot_lvtg.tactile.frame_check import TactileFrameCheckStep, stored_representations

    root = _calibration_root(config, dataset_meta)
    calibrations, stored = {}, {}
    if root is not None:
        stored = stored_representations(root)
        # Only the sizes are needed here; an unreadable calibration is reported by the enhancement step.
        with contextlib.suppress(CalibrationError):
            calibrations = load_dataset_calibrations(root)
    representations, sizes = {}, {}
    for key in tactile:
        camera = camera_name(key)
        if camera in calibrations:
            cal = calibrations[camera]
            sizes[key] = {"image_size": list(cal.image_size), "roi_size": list(cal.roi_size)}
        representations[key] = stored.get(camera, "rectified" if camera in calibrations else None)
    return TactileFrameCheckStep.for_features(tactile, representations, sizes)


def make_act_lvtg_pre_post_processors(
    config: ACTLVTGConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    dataset_meta: Any | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """The pre- and post-processing pipelines of `act_lvtg` (see the module docstring for the steps).

    Args:
        config: The policy config, with `input_features` set (from the dataset).
        dataset_stats: Dataset statistics for (un)normalisation (tactile stats are not used).
        dataset_meta: The dataset's metadata, to find its LVTG calibrations; defaults to the one
            `make_policy` recorded on the config.
    """
    s = make_default_policy_processor_steps(config, dataset_stats, normalizer_device=config.device)
    tactile = set(config.tactile_features)
    s.normalize.normalize_observation_keys = {key for key in config.input_features if key not in tactile}
    steps = [s.rename_observations, s.add_batch_dim]
    check = make_tactile_frame_check_step(config, dataset_meta)
    if check is not None:
        steps.append(check)
    steps.append(s.to_device)
    enhance = make_tactile_enhance_step(config, dataset_meta)
    if enhance is not None:
        steps.append(enhance)
    if config.tactile_mode == "pretrained":
        # Every RGB camera (the encoder's visual key is one of them) and the state; aliases cost nothing.
        steps.append(KeepRawInputsStep(keys=[*config.image_features, OBS_STATE]))
    steps.append(s.normalize)
    return make_policy_processor_pipelines(input_steps=steps, output_steps=[s.unnormalize, s.to_cpu])

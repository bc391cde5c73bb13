"""Which of a dataset's tactile frames get the contact enhancement: one decision for every consumer.

`lvtg-pretrain`, `lvtg-eval-encoder` and the `act_lvtg` preprocessor all read a dataset's tactile frames and
must agree on whether, and how, they are enhanced; they all call `resolve_tactile_enhancement` with the
same option values (``tactile_enhance``):

- ``never``: use the frames as stored.
- ``always``: enhance every tactile key; a key without a stored calibration is an error.
- ``auto``: enhance when the dataset stores a calibration for every tactile key; with none at all, use the
  frames as stored (a warning); with only some, an error (half-enhanced inputs are never what was meant).

Whatever the mode, a key whose frames `lvtg-convert-dataset` stored already enhanced is never enhanced a
second time, and frames stored raw (before undistortion and ROI) are rectified first.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_lvtg.constants import TACTILE_ENHANCE_MODES, camera_name
from lerobot_lvtg.datasets.tactile_calibration import (
    dataset_calibration_dir,
    load_dataset_calibrations,
    load_dataset_representations,
)
from lerobot_lvtg.tactile.calibration import TactileCalibration

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TactileEnhancement:
    """The resolved enhancement of a dataset's tactile keys.

    Attributes:
        calibrations: The keys to enhance, with their calibrations.
        rectify: Whether those keys are stored raw (rectify before enhancing).
        already_enhanced: Keys stored enhanced by `lvtg-convert-dataset` (used as they are).
        hashes: Content hash of the calibration of every key that ends up enhanced (both kinds).
    """

    calibrations: dict[str, TactileCalibration] = field(default_factory=dict)
    rectify: bool = False
    already_enhanced: list[str] = field(default_factory=list)
    hashes: dict[str, str] = field(default_factory=dict)

    @property
    def representation(self) -> str:
        """ "enhanced" when the consumer sees enhanced frames, else "as_stored" (what encoder configs record)."""
        return "enhanced" if self.calibrations or self.already_enhanced else "as_stored"

    def output_shapes(self) -> dict[str, list[int]]:
        """(C, H, W) of the keys whose shape changes (raw frames rectified to the ROI)."""
        if not self.rectify:
            return {}
        return {k: [3, c.roi_size[1], c.roi_size[0]] for k, c in self.calibrations.items()}

    def step(self):
        """The `lvtg_tactile_enhance` processor step for the keys to enhance, or None when there are none."""
        if not self.calibrations:
            return None
        from lerobot_lvtg.tactile.processor_tactile import TactileEnhanceStep

        return TactileEnhanceStep.from_calibrations(self.calibrations, rectify=self.rectify)


def resolve_tactile_enhancement(
    root: str | Path | None, tactile_keys: list[str], mode: str = "auto", option: str = "tactile_enhance"
) -> TactileEnhancement:
    """Decide how the tactile keys of the dataset at `root` are enhanced (see the module docstring).

    Args:
        root: Dataset root (its `meta/lvtg_calibration`), or None when there is no dataset (nothing stored).
        tactile_keys: Feature keys (`observation.images.tactile_left`).
        mode: "auto", "always" or "never".
        option: The user-facing name of `mode`, for error messages.

    Raises:
        ValueError: Unknown mode; a key without calibration under "always", or only some keys calibrated
            under "auto" (the message names the keys); raw and rectified keys mixed.
    """
    if mode not in TACTILE_ENHANCE_MODES:
        raise ValueError(f"`{option}` must be one of {list(TACTILE_ENHANCE_MODES)}. Got {mode!r}.")
    if mode == "never" or not tactile_keys:
        return TactileEnhancement()
    calibrations = load_dataset_calibrations(root) if root is not None else {}
    stored = load_dataset_representations(root) if root is not None else {}
    representation = {key: stored.get(camera_name(key), "rectified") for key in tactile_keys}
    already = [key for key in tactile_keys if representation[key] == "enhanced"]
    to_enhance = [key for key in tactile_keys if key not in already]
    hashes = {
        k: calibrations[camera_name(k)].content_hash() for k in already if camera_name(k) in calibrations
    }
    missing = [key for key in to_enhance if camera_name(key) not in calibrations]
    if missing and (mode == "always" or len(missing) < len(tactile_keys)):
        where = dataset_calibration_dir(root) if root is not None else "(no dataset)"
        why = "" if mode == "always" else f" while {sorted(set(tactile_keys) - set(missing))} are enhanced"
        raise ValueError(
            f"`{option}={mode}`: no LVTG calibration for tactile key(s) {missing} under {where} "
            f"(found: {sorted(calibrations)}){why}. Calibrate them (lvtg-calibrate, or "
            f"lvtg-attach-calibration), or set `{option}=never` to use the frames as stored."
        )
    if missing:
        logger.warning(
            f"No stored calibration for {missing}: tactile frames are used as stored, not enhanced "
            f"(`{option}=auto`)."
        )
        return TactileEnhancement()
    kinds = sorted({representation[key] for key in to_enhance})
    if len(kinds) > 1:
        raise ValueError(
            f"Tactile keys {to_enhance} are stored in mixed representations {kinds}; convert them to one "
            "(lvtg-convert-dataset) first."
        )
    by_key = {key: calibrations[camera_name(key)] for key in to_enhance}
    hashes.update({key: c.content_hash() for key, c in by_key.items()})
    return TactileEnhancement(by_key, kinds == ["raw"], already, hashes)

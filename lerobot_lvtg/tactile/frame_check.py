"""Processor step `lvtg_tactile_frame_check`: refuse tactile frames unlike the policy's training frames.

LeRobot compares a robot with a policy by camera names only, so a finger set to `output: raw` (96x128) in
front of a policy trained on rectified 48x64 frames would be resized (async server) or fed as is, and the
arm would move on wrong touch. This step sits in the policy's preprocessor right after batching and checks,
for each tactile key, the first observation's frame against what the checkpoint was trained on: the frame
size (every call) and the representation ("raw", "rectified" or "enhanced"; on the first observation after
construction or `reset()`). A mismatch raises `TactileFrameMismatchError`, before the policy runs, naming the
key and both sizes and representations. The policy server runs `check_shapes` on the robot's declared
features when a client connects, before any observation.

The representation of a live frame is read from the frame itself:

* size: with the training calibration's sizes known, a frame of the raw `image_size` is raw, one of the
  `roi_size` rectified or enhanced;
* enhanced or not: an enhanced frame is [dark, bright, corrected reference], and dark and bright are never
  both non-zero (`lerobot_lvtg.tactile.enhance`), so at least 99 % of its pixels have min(R, G) = 0 and its
  blue channel (the gel's reference) is not black. A camera frame of a lit gel has R and G well above the
  noise almost everywhere: when at least half of its pixels have min(R, G) > 8 grey levels it is not
  enhanced. Frames in between (a dark gel, a lossy enhanced video) are not judged.

Raw and rectified frames of the same size (a calibration whose ROI is the whole undistorted frame) cannot be
told apart, and then differ little.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor.pipeline import ObservationProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import OBS_IMAGES

from lerobot_lvtg.utils.errors import UsageError

REPRESENTATIONS = ("raw", "rectified", "enhanced")
# Enhanced-frame signature (see the module docstring), on float [0, 1] frames.
_ENHANCED_EXCLUSIVE_FRACTION = 0.99
_ENHANCED_MIN_REFERENCE = 0.05
_LIT_LEVEL = 8 / 255
_LIT_FRACTION = 0.5


class TactileFrameMismatchError(UsageError):
    """A robot's tactile frames differ in size or representation from the policy's training frames."""


def _shape(h: int, w: int) -> str:
    return f"({h}, {w}, 3)"


def frame_kind(frame: torch.Tensor) -> str | None:
    """A float [0, 1] frame (3, H, W), or the first of a batch (B, 3, H, W) or of a history (B, T, 3, H, W), is
    "enhanced", "not_enhanced" or None (not judged)."""
    x = frame.reshape(-1, *frame.shape[-3:])[0].detach().cpu()
    x = x.to(torch.float32) / 255 if x.dtype == torch.uint8 else x.to(torch.float32)
    low = torch.minimum(x[0], x[1])
    if (low == 0).float().mean() >= _ENHANCED_EXCLUSIVE_FRACTION and x[2].mean() >= _ENHANCED_MIN_REFERENCE:
        return "enhanced"
    if (low > _LIT_LEVEL).float().mean() >= _LIT_FRACTION:
        return "not_enhanced"
    return None


@dataclass
@ProcessorStepRegistry.register(name="lvtg_tactile_frame_check")
class TactileFrameCheckStep(ObservationProcessorStep):
    """Check tactile frames against the policy's training frames (see the module docstring).

    Args:
        frames: Per feature key (`observation.images.tactile_left`), a JSON object with `shape` [3, H, W]
            (the training frames'), `representation` ("raw" | "rectified" | "enhanced" | None: unknown, size
            checked only) and, when the training calibration is known, `image_size` and `roi_size` [w, h]
            (to name what a frame of another size is).
    """

    frames: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key, entry in self.frames.items():
            shape = entry.get("shape")
            if not (isinstance(shape, (list, tuple)) and len(shape) == 3):
                raise ValueError(f"`frames[{key!r}].shape` must be [3, height, width], got {shape!r}")
            representation = entry.get("representation")
            if representation is not None and representation not in REPRESENTATIONS:
                raise ValueError(
                    f"`frames[{key!r}].representation` must be one of {list(REPRESENTATIONS)} or null, "
                    f"got {representation!r}"
                )
        self._checked: set[str] = set()

    @classmethod
    def for_features(
        cls,
        features: dict[str, PolicyFeature],
        representations: dict[str, str | None] | None = None,
        calibration_sizes: dict[str, dict[str, list[int]]] | None = None,
    ) -> TactileFrameCheckStep:
        """Build from the policy's tactile features, with per-key representations and calibration sizes."""
        frames = {}
        for key, ft in features.items():
            entry: dict[str, Any] = {
                "shape": list(ft.shape),
                "representation": (representations or {}).get(key),
            }
            entry.update((calibration_sizes or {}).get(key, {}))
            frames[key] = entry
        return cls(frames=frames)

    # Checks ----------------------------------------------------------------------------------------

    def _describe(self, key: str, h: int, w: int, kind: str | None) -> str:
        """What a frame of size (h, w) is, as far as can be told ("raw frames", "rectified frames", ...)."""
        entry = self.frames[key]
        if entry.get("image_size") == [w, h] and entry.get("roi_size") != [w, h]:
            return "raw frames"
        if entry.get("roi_size") == [w, h] or kind is not None:
            if kind == "enhanced":
                return "enhanced frames"
            if kind == "not_enhanced":
                return "rectified frames" if entry.get("roi_size") == [w, h] else "non-enhanced frames"
            return "rectified or enhanced frames"
        return "frames"

    def _expected(self, key: str) -> str:
        entry = self.frames[key]
        _, h, w = entry["shape"]
        representation = entry.get("representation")
        what = f"{representation} frames" if representation else "frames"
        return f"{what} of shape {_shape(h, w)}"

    def _refuse(self, key: str, h: int, w: int, kind: str | None = None) -> None:
        camera = key.removeprefix(f"{OBS_IMAGES}.")
        raise TactileFrameMismatchError(
            f"tactile camera {camera!r} ({key}): the robot gives {self._describe(key, h, w, kind)} of shape "
            f"{_shape(h, w)}, but the policy was trained on {self._expected(key)}. Set the camera's `output` "
            "and calibration to those of the training data (or retrain on this camera's frames)."
        )

    def check_shapes(self, shapes: dict[str, tuple[int, ...]]) -> None:
        """Check frame sizes declared by a robot, (H, W, C) per feature key (`lerobot_features` shapes).

        Raises:
            TactileFrameMismatchError: A declared size differs from the training size, or a key is missing.
        """
        for key, entry in self.frames.items():
            _, h, w = entry["shape"]
            if key not in shapes:
                camera = key.removeprefix(f"{OBS_IMAGES}.")
                raise TactileFrameMismatchError(
                    f"tactile camera {camera!r} ({key}): the robot has no such camera, but the policy was "
                    f"trained on {self._expected(key)}; robot cameras: {sorted(shapes)}"
                )
            got_h, got_w = tuple(shapes[key])[:2]
            if (got_h, got_w) != (h, w):
                self._refuse(key, got_h, got_w)

    def check_frame(self, key: str, frame: torch.Tensor) -> None:
        """Check a batched frame (B, 3, H, W) of `key`: its size, and on first sight its representation."""
        entry = self.frames[key]
        _, h, w = entry["shape"]
        got_h, got_w = int(frame.shape[-2]), int(frame.shape[-1])
        if (got_h, got_w) != (h, w):
            self._refuse(key, got_h, got_w, frame_kind(frame) if frame.ndim >= 3 else None)
        if key in self._checked:
            return
        representation = entry.get("representation")
        if representation is not None:
            kind = frame_kind(frame)
            if (representation == "enhanced" and kind == "not_enhanced") or (
                representation != "enhanced" and kind == "enhanced"
            ):
                self._refuse(key, got_h, got_w, kind)
        self._checked.add(key)

    # LeRobot step API ------------------------------------------------------------------------------

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        for key in self.frames:
            frame = observation.get(key)
            if isinstance(frame, torch.Tensor):
                self.check_frame(key, frame)
        return observation

    def reset(self) -> None:
        self._checked.clear()

    def get_config(self) -> dict[str, Any]:
        return {"frames": {key: dict(entry) for key, entry in self.frames.items()}}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def stored_representations(root: str | Path) -> dict[str, str]:
    """What a dataset's tactile frames are, per camera name, where recorded.

    The calibration index's `representation` (`lvtg-convert-dataset`, `lvtg-attach-calibration`, the sim
    generator), else the camera `output` that `lvtg-record` wrote into `meta/lvtg_recording.json`.
    """
    from lerobot_lvtg.datasets.recording import RECORDING_FILE
    from lerobot_lvtg.datasets.tactile_calibration import load_dataset_representations

    found: dict[str, str] = {}
    recording = Path(root) / "meta" / RECORDING_FILE
    if recording.is_file():
        cameras = json.loads(recording.read_text()).get("cameras", {})
        found.update({name: e["output"] for name, e in cameras.items() if e.get("output") in REPRESENTATIONS})
    found.update(load_dataset_representations(root))
    return found

"""LeRobot processor step `lvtg_tactile_enhance`: the contact enhancement on batched torch tensors.

Placed in a policy's preprocessor (after `to_batch_processor`, where every image is a float [0, 1]
`(B, 3, H, W)` tensor, LEROBOT_NOTES §4), it replaces each configured `observation.images.<tactile>`
image by its enhanced version [dark, bright, corrected reference] / 255, the same numbers as the
NumPy path (`lerobot_lvtg.tactile.enhance`) divided by 255. With `rectify=True` it first applies the
fused undistortion + ROI map to raw frames, reproducing OpenCV's fixed-point bilinear `cv2.remap`
exactly (coordinates in 1/32 pixel, 15-bit integer weights; see `_fixed_point_taps`) with one gather, so
the rectified patch is bit-identical to `TactileRectifier`'s.

The per-key references (and maps) are the step's `state_dict()`, which LeRobot saves as safetensors
beside the pipeline JSON (`pipeline.py` `_save_pretrained`); `get_config()` holds only JSON constructor
kwargs (alpha, gain, sizes and the calibration hash), so a checkpoint re-applies exactly the transform
it was trained with, and a reload without the tensors fails loudly instead of enhancing against nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor.pipeline import ObservationProcessorStep, ProcessorStepRegistry

from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.tactile.enhance import BT601_WEIGHTS

# OpenCV's fixed-point remap: 5 fractional bits per coordinate (INTER_BITS), 15-bit weights
# (INTER_REMAP_COEF_BITS), both in opencv/modules/imgproc/src/imgwarp.cpp.
_REMAP_SUBPIXELS = 32
_REMAP_COEF_SCALE = 1 << 15


def _bilinear_weight_table() -> torch.Tensor:
    """OpenCV's integer bilinear weights per (fy, fx) sub-pixel cell, int64 (32, 32, 2, 2).

    As `initInterTab2D`: round the float32 products to 15 bits, then push the rounding error of the
    sum into the largest (or smallest) weight so that every cell sums to exactly 2^15.
    """
    steps = np.arange(_REMAP_SUBPIXELS, dtype=np.float32) / _REMAP_SUBPIXELS
    taps = np.stack([1 - steps, steps], axis=1).astype(np.float32)  # (32, 2)
    table = np.rint(taps[:, None, :, None] * taps[None, :, None, :] * _REMAP_COEF_SCALE).astype(np.int64)
    for fy in range(_REMAP_SUBPIXELS):
        for fx in range(_REMAP_SUBPIXELS):
            cell = table[fy, fx].reshape(4)
            diff = int(cell.sum()) - _REMAP_COEF_SCALE
            if diff:
                low, high = 0, 0
                for k in range(1, 4):  # OpenCV's scan: strict min, else strict max
                    if cell[k] < cell[low]:
                        low = k
                    elif cell[k] > cell[high]:
                        high = k
                cell[high if diff < 0 else low] -= diff
                table[fy, fx] = cell.reshape(2, 2)
    return torch.from_numpy(table)


def _fixed_point_taps(maps: torch.Tensor, raw_w: int, raw_h: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Gather indices (4, N) into a flattened raw frame and integer weights (4, N), float32, for the
    float maps (H, W, 2): OpenCV's `convertMaps` to CV_16SC2 plus its bilinear table. Neighbours outside
    the frame get weight 0 (BORDER_CONSTANT with 0)."""
    fixed = torch.round(maps.reshape(-1, 2).to(torch.float32) * _REMAP_SUBPIXELS).to(torch.int64)
    ix, iy = fixed[:, 0], fixed[:, 1]
    x0, y0 = ix >> 5, iy >> 5
    cells = _bilinear_weight_table()[iy & 31, ix & 31].reshape(
        -1, 4
    )  # (N, 4): (y0,x0) (y0,x1) (y1,x0) (y1,x1)
    xs = torch.stack([x0, x0 + 1, x0, x0 + 1])
    ys = torch.stack([y0, y0, y0 + 1, y0 + 1])
    inside = (xs >= 0) & (xs < raw_w) & (ys >= 0) & (ys < raw_h)
    index = (ys.clamp(0, raw_h - 1) * raw_w + xs.clamp(0, raw_w - 1)).contiguous()
    weights = (cells.T * inside).to(torch.float32).contiguous()
    return index, weights


_ENTRY_FIELDS = ("alpha", "gain", "roi_size", "image_size", "content_hash")


@dataclass
@ProcessorStepRegistry.register(name="lvtg_tactile_enhance")
class TactileEnhanceStep(ObservationProcessorStep):
    """Enhance (and optionally rectify) tactile images in a batched observation.

    Build it with `TactileEnhanceStep.from_calibrations(...)` (or, from a dataset's stored calibrations,
    `lerobot_lvtg.datasets.tactile_enhancement.resolve_tactile_enhancement(...).step()`); the constructor
    alone (what the pipeline loader calls) leaves the reference tensors empty until `load_state_dict`.

    Args:
        calibrations: Per feature key (`observation.images.tactile_left`), a JSON object with `alpha`,
            `gain`, `roi_size` [w, h], `image_size` [w, h] (of the raw frame) and `content_hash`.
        rectify: Input frames are raw (image_size) and are rectified first; otherwise they are already
            rectified (roi_size).
        allow_missing: Pass observations that lack a configured key through; by default that is an error.
    """

    calibrations: dict[str, dict[str, Any]] = field(default_factory=dict)
    rectify: bool = False
    allow_missing: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.calibrations, dict):
            raise CalibrationError(
                f"`calibrations` must map feature keys to objects, got {self.calibrations!r}"
            )
        for key, entry in self.calibrations.items():
            if not isinstance(entry, dict):
                raise CalibrationError(f"`calibrations[{key!r}]` must be an object, got {entry!r}")
            missing = [name for name in _ENTRY_FIELDS if name not in entry]
            if missing:
                raise CalibrationError(f"`calibrations[{key!r}]` is missing {missing}")
            for name in ("alpha", "gain"):
                if not isinstance(entry[name], (int, float)) or not math.isfinite(entry[name]):
                    raise CalibrationError(f"`calibrations[{key!r}].{name}` must be a finite number")
            for name in ("roi_size", "image_size"):
                size = entry[name]
                if not (
                    isinstance(size, (list, tuple))
                    and len(size) == 2
                    and all(isinstance(v, int) for v in size)
                ):
                    raise CalibrationError(f"`calibrations[{key!r}].{name}` must be [width, height] integers")
        self._references: dict[str, torch.Tensor] = {}
        self._maps: dict[str, torch.Tensor] = {}
        self._cache: dict[tuple[str, torch.device], tuple[torch.Tensor, ...]] = {}

    # Construction ----------------------------------------------------------------------------------

    @classmethod
    def from_calibrations(
        cls, calibrations: dict[str, TactileCalibration], rectify: bool = False, allow_missing: bool = False
    ) -> TactileEnhanceStep:
        """Build from calibrations keyed by feature key (`observation.images.tactile_left`)."""
        from lerobot_lvtg.tactile.rectify import TactileRectifier

        entries = {}
        state = {}
        for key, cal in calibrations.items():
            reference = cal.require_reference()
            entries[key] = {
                "alpha": cal.alpha,
                "gain": cal.gain,
                "roi_size": list(cal.roi_size),
                "image_size": list(cal.image_size),
                "content_hash": cal.content_hash(),
            }
            state[f"{key}.reference"] = torch.from_numpy(reference.copy())
            if rectify:
                map_x, map_y = TactileRectifier(cal).maps_float()
                state[f"{key}.map"] = torch.from_numpy(np.stack([map_x, map_y], axis=-1))
        step = cls(calibrations=entries, rectify=rectify, allow_missing=allow_missing)
        step.load_state_dict(state)
        return step

    # LeRobot step API ------------------------------------------------------------------------------

    def get_config(self) -> dict[str, Any]:
        return {
            "calibrations": {k: dict(v) for k, v in self.calibrations.items()},
            "rectify": self.rectify,
            "allow_missing": self.allow_missing,
        }

    def state_dict(self) -> dict[str, torch.Tensor]:
        state = {f"{key}.reference": ref for key, ref in self._references.items()}
        state.update({f"{key}.map": m for key, m in self._maps.items()})
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        expected = {f"{key}.reference" for key in self.calibrations}
        if self.rectify:
            expected |= {f"{key}.map" for key in self.calibrations}
        if set(state) != expected:
            raise CalibrationError(
                f"lvtg_tactile_enhance state has keys {sorted(state)}, expected {sorted(expected)}"
            )
        references, maps = {}, {}
        for key, entry in self.calibrations.items():
            roi_w, roi_h = entry["roi_size"]
            ref = state[f"{key}.reference"]
            if ref.dtype != torch.uint8 or tuple(ref.shape) != (roi_h, roi_w, 3):
                raise CalibrationError(
                    f"`{key}.reference` must be uint8 {(roi_h, roi_w, 3)} (roi_size), got {ref.dtype} {tuple(ref.shape)}"
                )
            references[key] = ref.detach().cpu().contiguous()
            if self.rectify:
                raw_maps = state[f"{key}.map"]
                if raw_maps.dtype != torch.float32 or tuple(raw_maps.shape) != (roi_h, roi_w, 2):
                    raise CalibrationError(f"`{key}.map` must be float32 {(roi_h, roi_w, 2)}")
                maps[key] = raw_maps.detach().cpu().contiguous()
        self._references, self._maps = references, maps
        self._cache.clear()

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        missing = [key for key in self.calibrations if key not in observation]
        if missing and not self.allow_missing:
            raise KeyError(f"lvtg_tactile_enhance: observation lacks tactile key(s) {missing}")
        for key in self.calibrations:
            if key in observation:
                observation[key] = self.enhance_tensor(key, observation[key])
        return observation

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """Tactile keys keep their type; with `rectify` their shape becomes (3, roi_h, roi_w)."""
        new_features = dict(features)
        obs = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        for key, entry in self.calibrations.items():
            if key in obs:
                roi_w, roi_h = entry["roi_size"]
                obs[key] = PolicyFeature(type=obs[key].type, shape=(3, roi_h, roi_w))
        new_features[PipelineFeatureType.OBSERVATION] = obs
        return new_features

    # The maths -------------------------------------------------------------------------------------

    def _buffers(self, key: str, device: torch.device) -> tuple[torch.Tensor, ...]:
        """Per-key constants on `device`: luma*W weights, I'_ref, the reference channel, the remap taps."""
        cached = self._cache.get((key, device))
        if cached is not None:
            return cached
        if key not in self._references:
            raise CalibrationError(
                f"lvtg_tactile_enhance has no reference for {key!r}: load the step's state "
                "(safetensors) or build it with from_calibrations()"
            )
        entry = self.calibrations[key]
        roi_w, roi_h = entry["roi_size"]
        y = torch.arange(roi_h, dtype=torch.float64)
        mask = torch.exp(-float(entry["alpha"]) * y / roi_h).to(torch.float32)  # W(y), paper eq. (I' = I W)
        luma = torch.tensor(BT601_WEIGHTS, dtype=torch.float32)
        weights = (luma[:, None] * mask[None, :])[None, :, :, None]  # (1, 3, H, 1), grey levels per unit
        ref = self._references[key].to(torch.float32).permute(2, 0, 1)[None]  # (1, 3, H, W) grey levels
        ref_corr = (ref * weights).sum(dim=1, keepdim=True)  # I'_ref (1, 1, H, W)
        ref_channel = torch.round(ref_corr.clamp(0, 255)) / 255
        taps = None
        if self.rectify:
            raw_w, raw_h = entry["image_size"]
            index, tap_weights = _fixed_point_taps(self._maps[key], raw_w, raw_h)
            taps = (index.to(device), tap_weights.to(device))
        buffers = (weights.to(device), ref_corr.to(device), ref_channel.to(device), taps)
        self._cache[(key, device)] = buffers
        return buffers

    @staticmethod
    def remap_fixed_point(
        grey_levels: torch.Tensor, taps: tuple[torch.Tensor, torch.Tensor], roi_size: list[int]
    ) -> torch.Tensor:
        """OpenCV's fixed-point bilinear remap of integer-valued (B, 3, h, w) float images.

        Sums of 4 products of <= 255 and <= 2^15 stay below 2^24, so float32 is exact here (and runs
        on any device); (sum + 2^14) >> 15 is OpenCV's rounding.
        """
        index, tap_weights = taps
        batch, channels = grey_levels.shape[:2]
        flat = grey_levels.reshape(batch, channels, -1)
        # torch.gather is by far the fastest gather on CPU here (index_select on the last dim is ~10x slower).
        gathered = torch.gather(flat, 2, index.reshape(1, 1, -1).expand(batch, channels, -1))
        gathered = gathered.reshape(batch, channels, *index.shape)  # (B, 3, 4, N)
        total = (gathered * tap_weights).sum(dim=2)  # (B, 3, N), exact integers
        rectified = torch.floor((total + _REMAP_COEF_SCALE // 2) / _REMAP_COEF_SCALE)
        roi_w, roi_h = roi_size
        return rectified.reshape(batch, channels, roi_h, roi_w)

    def enhance_tensor(self, key: str, images: torch.Tensor) -> torch.Tensor:
        """Enhance float [0, 1] images (3, H, W), (B, 3, H, W) or (B, T, 3, H, W) (a history of frames) of
        feature `key`; the same leading dimensions back."""
        if not isinstance(images, torch.Tensor):
            raise TypeError(
                f"lvtg_tactile_enhance: {key} must be a torch tensor, got {type(images).__name__}"
            )
        if images.ndim < 3 or images.ndim > 5 or images.shape[-3] != 3:
            raise ValueError(
                f"lvtg_tactile_enhance: {key} must be (B, 3, H, W) or (B, T, 3, H, W), got {tuple(images.shape)}"
            )
        leading = images.shape[:-3]
        x = images.reshape(-1, *images.shape[-3:])
        out_dtype = x.dtype if x.is_floating_point() else torch.float32
        x = x.to(torch.float32) / 255 if x.dtype == torch.uint8 else x.to(torch.float32)
        entry = self.calibrations[key]
        weights, ref_corr, ref_channel, taps = self._buffers(key, x.device)
        expected_w, expected_h = entry["image_size"] if self.rectify else entry["roi_size"]
        if tuple(x.shape[-2:]) != (expected_h, expected_w):
            field_name = "image_size" if self.rectify else "roi_size"
            raise CalibrationError(
                f"lvtg_tactile_enhance: {key} is {x.shape[-1]}x{x.shape[-2]} but the calibration's "
                f"`{field_name}` is {expected_w}x{expected_h}"
            )
        x = x * 255  # grey levels
        if taps is not None:
            x = self.remap_fixed_point(torch.round(x), taps, entry["roi_size"])
        cur = (x * weights).sum(dim=1, keepdim=True)  # I'_cur (B, 1, H, W)
        diff = (ref_corr - cur) * float(entry["gain"])
        dark = torch.round(diff.clamp(0, 255)) / 255
        bright = torch.round((-diff).clamp(0, 255)) / 255
        out = torch.cat([dark, bright, ref_channel.expand_as(dark)], dim=1).to(out_dtype)
        return out.reshape(*leading, *out.shape[1:])

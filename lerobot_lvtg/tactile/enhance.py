"""Contact information enhancement (paper, "Contact Information Enhancement"; after 9DTact).

Definitions, for a rectified RGB patch I of height H:

* grey(I) = 0.299 R + 0.587 G + 0.114 B (ITU-R BT.601 luma), computed in float (never uint8 subtraction,
  which wraps around);
* W(y) = exp(-alpha * y / H), y = 0 .. H-1 the row index from the top: the LEDs sit at the bottom edge,
  so the raw brightness grows roughly like exp(alpha * y / H) and W flattens it;
* I'_ref = grey(ref) * W, I'_cur = grey(cur) * W;
* dark = clip(gain * max(0, I'_ref - I'_cur), 0, 255), bright = clip(gain * max(0, I'_cur - I'_ref), 0, 255);
* I_enh = concat(dark, bright, clip(I'_ref, 0, 255)) as uint8 channels 0, 1, 2, rounded to nearest.

The gain (9DTact uses 3) makes a press of a few grey levels visible to a backbone; the third channel
keeps the gel's corrected appearance so that the image is not blank without contact.
"""

from __future__ import annotations

import cv2
import numpy as np

# ITU-R BT.601 luma weights for R, G, B.
BT601_WEIGHTS = (0.299, 0.587, 0.114)


def grey_levels(image: np.ndarray) -> np.ndarray:
    """BT.601 luma of an RGB image (H, W, 3) as float32 (H, W), in grey levels (0..255 for uint8)."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an RGB image (H, W, 3), got shape {image.shape}")
    r, g, b = BT601_WEIGHTS
    img = image.astype(np.float32)
    return r * img[..., 0] + g * img[..., 1] + b * img[..., 2]


def attenuation_mask(height: int, alpha: float) -> np.ndarray:
    """W(y) = exp(-alpha * y / H) for rows y = 0 .. H-1, float32 (H, 1) (broadcasts over columns)."""
    if int(height) < 1:
        raise ValueError(f"`height` must be positive, got {height}")
    y = np.arange(int(height), dtype=np.float64)[:, None]
    return np.exp(-float(alpha) * y / int(height)).astype(np.float32)


def _check_pair(current: np.ndarray, reference: np.ndarray) -> None:
    for name, img in (("current", current), ("reference", reference)):
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            desc = f"{img.dtype} {img.shape}" if isinstance(img, np.ndarray) else type(img).__name__
            raise ValueError(f"`{name}` must be a uint8 RGB image (H, W, 3), got {desc}")
    if current.shape != reference.shape:
        raise ValueError(
            f"`current` shape {current.shape} does not match `reference` shape {reference.shape}"
        )


def enhance(current: np.ndarray, reference: np.ndarray, alpha: float, gain: float) -> np.ndarray:
    """The enhanced tactile image uint8 (H, W, 3) = [dark, bright, corrected reference] (module docstring).

    This is the straightforward definition (float64, recomputes everything); `TactileEnhancer` is the
    precomputing per-frame version and gives the same result.
    """
    _check_pair(current, reference)
    mask = attenuation_mask(current.shape[0], alpha).astype(np.float64)
    ref = grey_levels(reference).astype(np.float64) * mask
    cur = grey_levels(current).astype(np.float64) * mask
    dark = np.clip(gain * np.maximum(0.0, ref - cur), 0, 255)
    bright = np.clip(gain * np.maximum(0.0, cur - ref), 0, 255)
    out = np.stack([dark, bright, np.clip(ref, 0, 255)], axis=-1)
    return np.rint(out).astype(np.uint8)


def _round_saturate(values: np.ndarray) -> np.ndarray:
    """uint8 of float32 values already offset by +0.5: clip to [0, 255] then truncate (round half up)."""
    _, values = cv2.threshold(values, 0, 0, cv2.THRESH_TOZERO)
    _, values = cv2.threshold(values, 255.0, 0, cv2.THRESH_TRUNC)
    return values.astype(np.uint8)


class TactileEnhancer:
    """Enhancement against a fixed reference, with everything that depends only on it computed once.

    Per frame it costs one float conversion, one luma conversion (`cv2.cvtColor` on float32 uses the
    exact BT.601 weights), one multiply and two subtractions, all in OpenCV's SIMD code: the numbers are
    those of `enhance` (rounding half up instead of half to even, so an exact .5 may differ by 1).

    Args:
        reference: Rectified no-contact reference, uint8 (H, W, 3).
        alpha: Attenuation rate of W(y).
        gain: Gain of the dark/bright channels.
    """

    def __init__(self, reference: np.ndarray, alpha: float, gain: float):
        _check_pair(reference, reference)
        self.shape = reference.shape
        self.alpha = float(alpha)
        self.gain = float(gain)
        height, width = reference.shape[:2]
        mask = attenuation_mask(height, alpha)  # W(y), (H, 1)
        self._ref = grey_levels(reference) * mask  # I'_ref, float32 (H, W)
        self._ref_channel = np.rint(np.clip(self._ref, 0, 255)).astype(np.uint8)
        # gain * W(y) per pixel, and gain * I'_ref offset by +-0.5 so that truncation rounds:
        # dark = gain * (I'_ref - I'_cur) = gain I'_ref - (gain W) grey(cur), bright = its negative.
        self._gain_mask = np.ascontiguousarray(np.broadcast_to(self.gain * mask, (height, width)), np.float32)
        gain_ref = (self.gain * self._ref).astype(np.float32)
        self._dark_offset = gain_ref + np.float32(0.5)
        self._bright_offset = gain_ref - np.float32(0.5)

    def __call__(self, current: np.ndarray) -> np.ndarray:
        """Enhance one rectified frame uint8 (H, W, 3) -> uint8 (H, W, 3); returns a new array."""
        if not isinstance(current, np.ndarray) or current.shape != self.shape or current.dtype != np.uint8:
            desc = (
                f"{current.dtype} {current.shape}"
                if isinstance(current, np.ndarray)
                else type(current).__name__
            )
            raise ValueError(f"`current` must be uint8 {self.shape} like the reference, got {desc}")
        grey = cv2.cvtColor(current.astype(np.float32), cv2.COLOR_RGB2GRAY)  # BT.601 luma, float32
        scaled = cv2.multiply(grey, self._gain_mask)  # gain * I'_cur
        dark = _round_saturate(cv2.subtract(self._dark_offset, scaled))
        bright = _round_saturate(cv2.subtract(scaled, self._bright_offset))
        return cv2.merge([dark, bright, self._ref_channel])

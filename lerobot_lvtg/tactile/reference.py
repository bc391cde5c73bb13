"""The no-contact reference frame and the choice of alpha for the attenuation mask W(y).

alpha is fitted from the reference as follows (the paper leaves the method open). Let m(y) be the mean
BT.601 grey level of row y of the rectified reference, y = 0 .. H-1. The LED gradient is modelled as
m(y) ~ c * exp(alpha * y / H), so log m(y) = log c + alpha * y / H is a straight line in y / H and alpha
is its least-squares slope. This is exactly the alpha for which the corrected log row brightness
log(m(y) * W(y)) = log m(y) - alpha * y / H has no linear trend left (its least-squares line is
horizontal), i.e. the row brightness of I'_ref = I_ref * W is as flat as the exponential mask can make
it. Fitting in log space weights every row equally by relative error, so the bright bottom rows do not
dominate; rows darker than `min_level` (where log is dominated by noise) are left out.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from lerobot_lvtg.tactile.enhance import grey_levels


def average_frames(frames: Iterable[np.ndarray]) -> np.ndarray:
    """Pixel-wise mean of uint8 RGB frames (accumulated in float64), rounded to uint8 (H, W, 3).

    9DTact averages 10 no-contact frames; the mean removes sensor noise from the reference.
    """
    total = None
    count = 0
    for i, frame in enumerate(frames):
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"reference frame {i} must be uint8 (H, W, 3), got {frame.dtype} {frame.shape}")
        if total is None:
            total = np.zeros(frame.shape, np.float64)
        elif frame.shape != total.shape:
            raise ValueError(f"reference frame {i} has shape {frame.shape}, expected {total.shape}")
        total += frame
        count += 1
    if count == 0:
        raise ValueError("no frames to average for the reference")
    return np.rint(total / count).astype(np.uint8)


def fit_alpha(reference: np.ndarray, min_level: float = 1.0) -> float:
    """alpha = least-squares slope of log(row-mean grey) against y / H (see the module docstring).

    Args:
        reference: Rectified no-contact reference, (H, W, 3).
        min_level: Rows whose mean grey level is below this are ignored.

    Raises:
        ValueError: Fewer than two rows are bright enough to fit.
    """
    grey = grey_levels(reference).astype(np.float64)
    height = grey.shape[0]
    rows = grey.mean(axis=1)
    y = np.arange(height, dtype=np.float64) / height
    keep = rows >= min_level
    if keep.sum() < 2:
        raise ValueError(
            f"cannot fit alpha: only {int(keep.sum())} rows of the reference have a mean grey level >= "
            f"{min_level} (is the gel lit?)"
        )
    slope, _ = np.polyfit(y[keep], np.log(rows[keep]), deg=1)
    return float(slope)


def row_flatness(image: np.ndarray, alpha: float) -> float:
    """Relative spread (std / mean) of the row-mean grey levels of image * W(y); 0 is perfectly flat."""
    grey = grey_levels(image).astype(np.float64)
    height = grey.shape[0]
    rows = grey.mean(axis=1) * np.exp(-alpha * np.arange(height) / height)
    return float(rows.std() / max(rows.mean(), 1e-9))

"""Checks of recorded numbers before they are written: a NaN or inf in a state or an action poisons the
dataset's statistics (`meta/stats.json`) and every policy normalised with them."""

from __future__ import annotations

import numpy as np

from lerobot_lvtg.utils.errors import UsageError

# Features whose values must be finite (LeRobot's state and action keys and their sub-keys).
FINITE_KEY_PREFIXES = ("observation.state", "action", "observation.environment_state")


class NonFiniteValueError(UsageError):
    """A state or action holds NaN or +-inf; the message names where and the first index."""


def first_non_finite(values) -> tuple[tuple[int, ...], float] | None:
    """The index and value of the first NaN / inf in `values` (row-major order), or None if all are finite.

    Non-numeric arrays (strings, objects) are not checked.
    """
    arr = np.asarray(values)
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.complexfloating)):
        return None
    bad = ~np.isfinite(arr)
    if not bad.any():
        return None
    flat = int(np.flatnonzero(bad.reshape(-1))[0])
    index = tuple(int(i) for i in np.unravel_index(flat, arr.shape)) if arr.ndim else ()
    return index, float(arr.reshape(-1)[flat].real)


def require_finite(values, where: str) -> None:
    """Raise `NonFiniteValueError` naming `where` and the first index if `values` holds a NaN or an inf."""
    found = first_non_finite(values)
    if found is not None:
        index, value = found
        at = f" at index {list(index)}" if index else ""
        raise NonFiniteValueError(f"{where}: non-finite value {value}{at}; states and actions must be finite")


def require_finite_frame(frame: dict, where: str) -> None:
    """`require_finite` on the state / action entries of a LeRobot frame dict (images are not checked)."""
    for key, value in frame.items():
        if isinstance(key, str) and key.startswith(FINITE_KEY_PREFIXES):
            if hasattr(value, "detach"):  # a torch tensor
                value = value.detach().cpu().numpy()
            require_finite(value, f"{where}, {key}")

"""Per-step traces of sim episodes: what the controller commanded, where the hand went, what the pads felt.

A trace shows *how* an episode failed, which the metrics do not: a grip that kept closing after both pads
touched, one pad pushing the object alone, a lift before the hold. `lvtg-sim-eval --trace_path=...` writes
one JSON object per control step (JSON Lines).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lerobot_lvtg.utils.io import write_text_atomic

if TYPE_CHECKING:
    from lerobot_lvtg.sim.env import LVTGSimEnv


def step_record(seed: int, action: np.ndarray, obs: dict, info: dict, env: LVTGSimEnv) -> dict:
    """One control step, read after `env.step(action)` returned `obs` and `info`."""
    touch = env.sim_task.physics.touch()
    return {
        "seed": int(seed),
        "step": int(info["step"]),
        "action": [float(a) for a in np.asarray(action).reshape(-1)],
        "state": [float(s) for s in obs["agent_pos"]],
        # Pads: (left, right) = (+y, -y) side of the hand; N.
        "pad_normal": [float(f) for f in env.sim_task.physics.pad_normal_forces()],
        "pad_shear": [float(f) for f in touch.shear],
        "slip": bool(info["slip"]),
        "damage": bool(info["damage"]),
        "failure": str(info["failure"]),
    }


def write_trace(path: str | Path, records: list[dict]) -> None:
    """The records as JSON Lines, written atomically (a failed run leaves no half-written trace)."""
    write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in records))

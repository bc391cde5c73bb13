"""State-relative action targets for `act_lvtg`: some action dimensions predicted as offsets from the state.

Why: with absolute targets normalised by the dataset's spread, the decisions touch must drive are tiny. On
the simulated fragile grasp the expert closes 0.15 mm per step near contact, 0.03 of the gripper target's
standard deviation (5.6 mm); the same step is 0.55 of the spread of `action[t] - state[t]`. Predicting
`action[t + k] - state[t]`, standardised per chunk step k ("horizon-wise" statistics: the spread grows
with k), gives the network that resolution and makes "hold the current grip" the easy output (zero).

The conversion lives inside the policy, not in processor steps, for one reason: every action of a chunk
is relative to the state at the chunk's *start*. LeRobot's `RelativeActionsProcessorStep` /
`AbsoluteActionsProcessorStep` pair adds the most recent state in the postprocessor, which is the anchor
only for the first action of a chunk; with an action queue or temporal ensembling the later actions
would be shifted by the motion since. Here each predicted chunk is converted back to absolute
(normalised) targets with its own anchor before ACT's queue or ensembler sees it, so the policy's
outputs, and its postprocessor, are exactly those of an absolute-target ACT.

All conversions happen in the normaliser's units: the preprocessor hands the policy normalised state and
actions, so the codec carries the affine maps of the normaliser for the converted dimensions and the
horizon-wise statistics of the offsets, as buffers saved in `model.safetensors`.

The anchor is the state at the chunk's start ("state", default) or the action commanded one control step
before it ("previous_action"). A state anchor closes a loop through the measured joint: while a grip
holds a compliant object, a slightly too open offset lets the object expand, the measured opening
grows, and the next target with it, so the grip creeps open until the object slides. Offsets from the
previous command make "hold" an offset of zero that the measured opening does not move. At an
episode's first step there is no previous command, and the state is the anchor, in training and at
inference alike.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from lerobot.configs.types import NormalizationMode
from torch import Tensor, nn

from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import RELATIVE_ACTION_ANCHORS

# The normaliser's epsilon (`NormalizerProcessorStep.eps`): MEAN_STD divides by std + eps.
NORMALIZER_EPS = 1e-8
# Floor of an offset's spread, in action units: a dimension that never moves at some chunk step would
# otherwise divide by zero.
MIN_OFFSET_STD = 1e-6


def resolve_action_dims(
    tokens: list[str], action_names: list[str] | None, action_dim: int, field: str = "relative_action_joints"
) -> list[int]:
    """Indices of the action dimensions whose name equals or contains one of `tokens` (case-insensitive);
    `field` is the config field the tokens come from, named in the errors.

    Raises:
        ValueError: names are unknown, or a token matches no action dimension (the message lists them).
    """
    if not tokens:
        return []
    if action_names is None or len(action_names) != action_dim:
        raise ValueError(
            f"`{field}={tokens}` selects action dimensions by name, but the dataset's "
            f"action feature has no names for its {action_dim} dimensions (meta/info.json `names`)."
        )
    names = [str(n).lower() for n in action_names]
    dims = []
    for token in tokens:
        hits = [i for i, n in enumerate(names) if token.lower() == n or token.lower() in n]
        if not hits:
            raise ValueError(f"`{field}` entry {token!r} matches no action dimension; names: {action_names}.")
        dims.extend(hits)
    return sorted(set(dims))


def check_state_alignment(dims: list[int], action_names: list[str], state_names: list[str] | None) -> None:
    """The offset of action dimension i is taken from state dimension i: their names must agree."""
    if state_names is None:
        return
    for i in dims:
        if i >= len(state_names) or str(state_names[i]) != str(action_names[i]):
            got = state_names[i] if i < len(state_names) else "<missing>"
            raise ValueError(
                f"Relative action dimension {i} ({action_names[i]!r}) is taken relative to state dimension {i}, "
                f"which is {got!r}; reorder the state so that it matches the action, or make it absolute."
            )


def anchor_series(state: np.ndarray, action: np.ndarray, anchor: str) -> np.ndarray:
    """Per frame t of one episode, the value the targets of the chunk starting at t are offsets from:
    state[t], or action[t - 1] with state[0] at the first frame ("previous_action")."""
    if anchor == "state":
        return state
    if anchor == "previous_action":
        return np.concatenate([state[:1], action[:-1]])
    raise ValueError(
        f"`relative_action_anchor` must be one of {list(RELATIVE_ACTION_ANCHORS)}. Got {anchor!r}."
    )


def offset_statistics(
    states: list[np.ndarray],
    actions: list[np.ndarray],
    dims: list[int],
    horizon: int,
    anchor: str = "state",
    centred: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (horizon, len(dims)) of action[t + k, d] - anchor[t, d] over every episode and valid t
    (`anchor_series`); not `centred`, zero and the root mean square instead (a standardisation about zero).

    Pairs that run past an episode's end are left out: LeRobot pads them and ACT masks their loss.
    """
    sums = np.zeros((horizon, len(dims)))
    squares = np.zeros((horizon, len(dims)))
    counts = np.zeros((horizon, 1))
    for state, action in zip(states, actions, strict=True):
        s = anchor_series(state, action, anchor)[:, dims].astype(np.float64)
        a = action[:, dims].astype(np.float64)
        for k in range(min(horizon, len(a))):
            diff = a[k:] - s[: len(a) - k]
            sums[k] += diff.sum(0)
            squares[k] += (diff**2).sum(0)
            counts[k] += len(diff)
    if np.any(counts == 0):
        raise ValueError(f"Every episode is shorter than the chunk ({horizon} steps): no offset statistics.")
    if not centred:
        return np.zeros_like(sums), np.sqrt(squares / counts)
    mean = sums / counts
    std = np.sqrt(np.maximum(squares / counts - mean**2, 0.0))
    return mean, std


def command_lead_statistics(
    states: list[np.ndarray], actions: list[np.ndarray], dims: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (len(dims),) of the previous command's lead over the state, action[t - 1, d] -
    state[t, d] (zero at an episode's first frame), over every frame of every episode."""
    leads = [
        (anchor_series(state, action, "previous_action") - state)[:, dims].astype(np.float64)
        for state, action in zip(states, actions, strict=True)
    ]
    if not leads:
        raise ValueError("No episodes to compute the previous command's lead from.")
    lead = np.concatenate(leads)
    return lead.mean(0), lead.std(0)


def read_episode_columns(root: str | Path, state_key: str, action_key: str) -> tuple[list, list]:
    """State and action arrays per episode from a LeRobot v3 dataset's parquet files (no images read)."""
    import pyarrow.parquet as pq

    files = sorted((Path(root) / "data").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"No parquet data files under {Path(root) / 'data'}.")
    by_episode: dict[int, list] = {}
    for f in files:
        table = pq.read_table(f, columns=["episode_index", "frame_index", state_key, action_key])
        ep = table.column("episode_index").to_numpy()
        frame = table.column("frame_index").to_numpy()
        state = np.stack(table.column(state_key).to_numpy(zero_copy_only=False))
        action = np.stack(table.column(action_key).to_numpy(zero_copy_only=False))
        for e in np.unique(ep):
            m = ep == e
            by_episode.setdefault(int(e), []).append((frame[m], state[m], action[m]))
    states, actions = [], []
    for e in sorted(by_episode):
        frame = np.concatenate([p[0] for p in by_episode[e]])
        order = np.argsort(frame, kind="stable")
        states.append(np.concatenate([p[1] for p in by_episode[e]])[order])
        actions.append(np.concatenate([p[2] for p in by_episode[e]])[order])
    return states, actions


def _affine(stats: dict | None, mode: NormalizationMode, dims: list[int], what: str) -> tuple[Tensor, Tensor]:
    """(scale, offset) such that the normaliser computes normalised = (raw - offset) / scale."""
    n = len(dims)
    if mode is NormalizationMode.IDENTITY:
        return torch.ones(n), torch.zeros(n)
    if stats is None:
        raise ValueError(f"Relative actions need the dataset statistics of {what!r}.")

    def get(name: str) -> Tensor:
        if name not in stats:
            raise ValueError(f"Relative actions with {mode.value} normalisation need {what!r} stat {name!r}.")
        return torch.as_tensor(np.asarray(stats[name], dtype=np.float64)).reshape(-1)[dims]

    if mode is NormalizationMode.MEAN_STD:
        return (get("std") + NORMALIZER_EPS).float(), get("mean").float()
    if mode is NormalizationMode.MIN_MAX:
        lo, hi = get("min"), get("max")
        denom = torch.where(hi - lo == 0, torch.full_like(lo, NORMALIZER_EPS), hi - lo)
        return (denom / 2).float(), (lo + denom / 2).float()
    raise ValueError(
        f"Relative actions support MEAN_STD, MIN_MAX and IDENTITY normalisation of {what!r}, got {mode.value}."
    )


class RelativeActionCodec(nn.Module):
    """Converts normalised absolute action chunks to standardised relative ones and back.

    For each converted dimension d and chunk step k, with the normaliser's affine maps raw = n * s + o:
        encode: r[k] = ((a_n[k] * s_a + o_a) - anchor - mean[k]) / std[k]
        decode: a_n[k] = ((r[k] * std[k] + mean[k]) + anchor - o_a) / s_a
    where the anchor (`anchor`, raw units) is the state at the chunk's start, q_n * s_q + o_q, or the
    previous command, p_n * s_a + o_a. Other dimensions pass through unchanged.
    """

    def __init__(self, dims: list[int], horizon: int):
        super().__init__()
        n = len(dims)
        self.register_buffer("dims", torch.tensor(dims, dtype=torch.long))
        self.register_buffer("action_scale", torch.ones(n))
        self.register_buffer("action_offset", torch.zeros(n))
        self.register_buffer("state_scale", torch.ones(n))
        self.register_buffer("state_offset", torch.zeros(n))
        self.register_buffer("offset_mean", torch.zeros(horizon, n))
        self.register_buffer("offset_std", torch.ones(horizon, n))

    def set_statistics(
        self,
        action_stats: dict,
        state_stats: dict,
        action_mode: NormalizationMode,
        state_mode: NormalizationMode,
        offset_mean: np.ndarray,
        offset_std: np.ndarray,
    ) -> None:
        self.set_normalisation(action_stats, state_stats, action_mode, state_mode)
        self.offset_mean.copy_(torch.as_tensor(offset_mean, dtype=torch.float32))
        self.offset_std.copy_(torch.as_tensor(np.maximum(offset_std, MIN_OFFSET_STD), dtype=torch.float32))

    def set_normalisation(
        self,
        action_stats: dict,
        state_stats: dict,
        action_mode: NormalizationMode,
        state_mode: NormalizationMode,
    ) -> None:
        """The constants that undo the processor's normalisation of actions and states (the dataset's
        statistics the normalizer step uses), leaving the offsets' standardisation as it is."""
        dims = self.dims.tolist()
        for prefix, stats, mode, what in (
            ("action", action_stats, action_mode, "action"),
            ("state", state_stats, state_mode, "observation.state"),
        ):
            scale, offset = _affine(stats, mode, dims, what)
            getattr(self, f"{prefix}_scale").copy_(scale)
            getattr(self, f"{prefix}_offset").copy_(offset)

    def anchor(
        self, state_n: Tensor, previous_action_n: Tensor | None = None, previous_valid: Tensor | None = None
    ) -> Tensor:
        """(B, n) raw anchor values of the converted dims: the previous command (B, A) where given and
        valid (`previous_valid` (B,) bool, default all), else the state (B, S)."""
        from_state = state_n[:, self.dims] * self.state_scale + self.state_offset
        if previous_action_n is None:
            return from_state
        from_action = previous_action_n[:, self.dims] * self.action_scale + self.action_offset
        if previous_valid is None:
            return from_action
        return torch.where(previous_valid[:, None], from_action, from_state)

    def encode(self, actions_n: Tensor, anchor: Tensor) -> Tensor:
        """(B, T, A) normalised absolute actions -> the same with the converted dims relative to `anchor`."""
        horizon = actions_n.shape[1]
        raw = actions_n[..., self.dims] * self.action_scale + self.action_offset
        rel = (raw - anchor[:, None] - self.offset_mean[:horizon]) / self.offset_std[:horizon]
        out = actions_n.clone()
        out[..., self.dims] = rel.to(out.dtype)
        return out

    def decode(self, relative: Tensor, anchor: Tensor) -> Tensor:
        """Inverse of `encode`: model outputs (B, T, A) -> normalised absolute actions."""
        horizon = relative.shape[1]
        raw = relative[..., self.dims] * self.offset_std[:horizon] + self.offset_mean[:horizon]
        raw = raw + anchor[:, None]
        out = relative.clone()
        out[..., self.dims] = ((raw - self.action_offset) / self.action_scale).to(out.dtype)
        return out

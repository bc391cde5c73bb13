"""Resampling asynchronous streams onto one clock at a fixed frame rate.

Every stream is a list of message timestamps (integer nanoseconds, in any order). The common clock is
the grid t_k = t_0 + k / fps over the interval where all streams have data, t_0 = the latest first
message and t_end = the earliest last message. For each grid time every stream contributes one message:

* ``nearest``: the message closest in time (ties go to the older one); |offset| <= half the stream's
  period on a regular stream, but the chosen message may lie up to that much in the future;
* ``nearest_older``: the latest message at or before t_k (causal, what a live `read_latest()` would
  have returned); 0 <= offset < one stream period.

offset = t_k - t_message (seconds; positive = the message is older than the grid time). A grid frame is
accepted only when every stream's |offset| is within the tolerance; refused frames split the recording
into segments of consecutive accepted frames (a dropped-frame gap longer than the tolerance cannot be
bridged without inventing data).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from lerobot_lvtg.data_import.errors import DataImportError

SyncMode = Literal["nearest", "nearest_older"]
SYNC_MODES = ("nearest", "nearest_older")
NS_PER_S = 1_000_000_000


@dataclass
class StreamSync:
    """How one stream was sampled on the grid.

    Attributes:
        indices: (N,) position of the chosen message in the stream's input order, per grid frame.
        stamps_ns: (N,) timestamp of the chosen message, per grid frame.
        offsets_s: (N,) grid time minus message time, seconds, per grid frame.
        refused: (N,) True where this stream's |offset| exceeds the tolerance.
    """

    indices: np.ndarray
    stamps_ns: np.ndarray
    offsets_s: np.ndarray
    refused: np.ndarray


@dataclass
class SyncResult:
    """All streams sampled on one grid; see the module docstring for the definitions.

    Attributes:
        grid_ns: (N,) grid times, nanoseconds.
        streams: Per-stream sampling, keyed like the input.
        accepted: (N,) True where every stream is within the tolerance.
        tolerance_s: The tolerance used.
        mode: The sync mode used.
    """

    grid_ns: np.ndarray
    streams: dict[str, StreamSync]
    accepted: np.ndarray
    tolerance_s: float
    mode: str
    fps: int = 0
    spans_ns: dict[str, tuple[int, int]] = field(default_factory=dict)

    def segments(self, min_length: int = 1) -> list[tuple[int, int]]:
        """Maximal runs of accepted grid frames as half-open ranges [start, stop), at least `min_length` long."""
        runs = []
        start = None
        for k, ok in enumerate(self.accepted.tolist() + [False]):
            if ok and start is None:
                start = k
            elif not ok and start is not None:
                if k - start >= min_length:
                    runs.append((start, k))
                start = None
        return runs

    def max_accepted_offset_s(self, name: str) -> float:
        """The largest |offset| of a stream over the accepted frames (0 when none was accepted)."""
        offsets = np.abs(self.streams[name].offsets_s[self.accepted])
        return float(offsets.max()) if offsets.size else 0.0

    def report(self) -> dict[str, dict]:
        """Per stream: largest and mean accepted |offset| and how many grid frames it caused to be refused."""
        out = {}
        for name, stream in self.streams.items():
            accepted = np.abs(stream.offsets_s[self.accepted])
            out[name] = {
                "max_offset_s": float(accepted.max()) if accepted.size else 0.0,
                "mean_offset_s": float(accepted.mean()) if accepted.size else 0.0,
                "frames_refused": int(stream.refused.sum()),
            }
        return out


def make_grid(
    spans_ns: dict[str, tuple[int, int]], fps: int, labels: dict[str, str] | None = None
) -> np.ndarray:
    """Grid times (int64 ns) at `fps` over the interval covered by every stream.

    Raises:
        DataImportError: The streams do not overlap in time (the message lists each stream's span).
    """
    if fps <= 0:
        raise DataImportError(f"`fps` must be positive, got {fps}")
    if not spans_ns:
        raise DataImportError("no streams to synchronise")
    labels = labels or {}
    start = max(first for first, _ in spans_ns.values())
    stop = min(last for _, last in spans_ns.values())
    if start > stop:
        spans = "; ".join(
            f"{labels.get(name, name)}: {first / NS_PER_S:.3f}..{last / NS_PER_S:.3f} s"
            for name, (first, last) in spans_ns.items()
        )
        raise DataImportError(f"no overlap in time between the streams ({spans})")
    count = int(np.floor((stop - start) * fps / NS_PER_S + 1e-9)) + 1
    # Integer nanoseconds, rounded once per frame so that errors do not accumulate.
    return start + np.rint(np.arange(count, dtype=np.float64) * (NS_PER_S / fps)).astype(np.int64)


def sample_stream(
    stamps_ns: np.ndarray, grid_ns: np.ndarray, mode: SyncMode
) -> tuple[np.ndarray, np.ndarray]:
    """For each grid time, the position (in input order) of the chosen message and its offset in seconds."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    order = np.argsort(stamps_ns, kind="stable")
    sorted_ns = stamps_ns[order]
    older = np.searchsorted(sorted_ns, grid_ns, side="right") - 1  # latest message at or before t
    if np.any(older < 0):
        raise DataImportError("a grid time precedes the first message of a stream (grid not inside the span)")
    chosen = older.copy()
    if mode == "nearest":
        newer = np.minimum(older + 1, len(sorted_ns) - 1)
        # Strictly closer only: ties keep the older message.
        take_newer = (sorted_ns[newer] - grid_ns) < (grid_ns - sorted_ns[older])
        chosen = np.where(take_newer, newer, older)
    elif mode != "nearest_older":
        raise DataImportError(f"`sync` must be one of {list(SYNC_MODES)}, got {mode!r}")
    offsets_s = (grid_ns - sorted_ns[chosen]) / NS_PER_S
    return order[chosen], offsets_s


def sync_streams(
    stamps_ns: dict[str, np.ndarray],
    fps: int,
    mode: SyncMode = "nearest",
    tolerance_s: float | None = None,
    labels: dict[str, str] | None = None,
) -> SyncResult:
    """Sample every stream on one grid at `fps` (module docstring).

    Args:
        stamps_ns: Message timestamps per stream, integer nanoseconds, any order.
        fps: Grid rate.
        mode: "nearest" or "nearest_older".
        tolerance_s: Largest accepted |offset|; None means one grid period (1 / fps).
        labels: Names used in error messages (e.g. the ROS topic), per stream.

    Raises:
        DataImportError: A stream is empty, the streams do not overlap, or the mode is unknown.
    """
    if mode not in SYNC_MODES:
        raise DataImportError(f"`sync` must be one of {list(SYNC_MODES)}, got {mode!r}")
    labels = labels or {}
    tolerance = 1.0 / fps if tolerance_s is None else float(tolerance_s)
    if not np.isfinite(tolerance) or tolerance < 0:
        raise DataImportError(f"`tolerance_s` must be a non-negative number, got {tolerance_s}")
    spans = {}
    for name, stamps in stamps_ns.items():
        if len(stamps) == 0:
            raise DataImportError(f"{labels.get(name, name)} has no messages")
        stamps = np.asarray(stamps, dtype=np.int64)
        spans[name] = (int(stamps.min()), int(stamps.max()))
    grid = make_grid(spans, fps, labels)
    streams = {}
    accepted = np.ones(len(grid), dtype=bool)
    for name, stamps in stamps_ns.items():
        stamps = np.asarray(stamps, dtype=np.int64)
        indices, offsets = sample_stream(stamps, grid, mode)
        # A nanosecond of slack so that an offset of exactly the tolerance is accepted despite rounding.
        refused = np.abs(offsets) > tolerance + 1e-9
        accepted &= ~refused
        streams[name] = StreamSync(
            indices=indices, stamps_ns=stamps[indices], offsets_s=offsets, refused=refused
        )
    return SyncResult(
        grid_ns=grid,
        streams=streams,
        accepted=accepted,
        tolerance_s=tolerance,
        mode=mode,
        fps=fps,
        spans_ns=spans,
    )

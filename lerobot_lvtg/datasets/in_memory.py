"""A `LeRobotDataset` decoded once into memory, for training on small datasets with few CPU cores.

`LeRobotDataset.__getitem__` pays for decoding on every sample, and more than it looks: an action chunk
(`delta_timestamps` of H frames) is read as H whole rows, so every image column of those rows is decoded
too (measured on a sim dataset: 63 PNG decodes per sample for a 20-step chunk and three cameras, 25-35 ms
of a batch-8 step's ~0.3 s of data loading on 2 cores). A dataset of a few hundred episodes at sim
resolution fits in memory many times over, so `InMemoryLeRobotDataset` decodes each frame exactly once
and serves samples by indexing tensors. It returns the same dict as the wrapped dataset, frame for frame
(same keys, values, dtypes, padding masks, image transforms and task strings), and forwards every other
attribute (`meta`, `episodes`, ...) to it, so LeRobot's training loop and sampler use it unchanged.
"""

from __future__ import annotations

import logging
from typing import Any

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

logger = logging.getLogger(__name__)


class InMemoryLeRobotDataset(torch.utils.data.Dataset):
    """Every frame of `dataset` decoded once; samples assembled from memory exactly as `dataset` would.

    Images whose float values are exactly uint8 / 255 (PNG frames, decoded video) are held as uint8 and
    converted back per sample (bit-identical), a quarter of the memory.
    """

    def __init__(self, dataset: LeRobotDataset):
        self._dataset = dataset
        meta = dataset.meta
        # The same frames with no chunk expansion and no augmentation: one decode per frame.
        plain = LeRobotDataset(
            dataset.repo_id,
            root=dataset.root,
            episodes=dataset.episodes,
            tolerance_s=dataset.tolerance_s,
            video_backend=dataset._video_backend,
        )
        rows = [plain[i] for i in range(len(plain))]
        self._columns: dict[str, Any] = {}
        self._uint8_images: set[str] = set()
        for key, first in rows[0].items():
            if key == "task":  # recomputed from task_index, as the reader does
                continue
            values = [row[key] for row in rows]
            if not isinstance(first, torch.Tensor):
                self._columns[key] = values
                continue
            column = torch.stack(values)
            if key in meta.camera_keys and column.is_floating_point():
                as_uint8 = (column * 255).round().clamp(0, 255).to(torch.uint8)
                if torch.equal(as_uint8.to(column.dtype) / 255, column):
                    column = as_uint8
                    self._uint8_images.add(key)
            self._columns[key] = column
        episode_index = self._columns["episode_index"]
        starts = torch.as_tensor(list(meta.episodes["dataset_from_index"]))
        ends = torch.as_tensor(list(meta.episodes["dataset_to_index"]))
        self._episode_start = starts[episode_index]
        self._episode_end = ends[episode_index]
        # Absolute frame index -> row of this (possibly episode-filtered) dataset.
        absolute = self._columns["index"]
        self._row_of = torch.full((int(absolute.max()) + 1,), -1, dtype=torch.long)
        self._row_of[absolute] = torch.arange(len(absolute))
        self._delta_indices = dataset._ensure_reader().delta_indices
        self._tasks = list(meta.tasks.index)
        logger.info(
            "Decoded %d frames into memory (%.1f MB of tensors)",
            len(rows),
            sum(c.numel() * c.element_size() for c in self._columns.values() if isinstance(c, torch.Tensor))
            / 1e6,
        )

    def __len__(self) -> int:
        return len(self._columns["index"])

    def __getattr__(self, name: str):
        # Only reached for attributes not set in __init__: `meta`, `episodes`, `num_frames`, ...
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._dataset, name)

    def _value(self, key: str, rows) -> Any:
        column = self._columns[key]
        if not isinstance(column, torch.Tensor):
            return column[rows] if isinstance(rows, int) else [column[r] for r in rows.tolist()]
        value = column[rows]
        if key in self._uint8_images:
            value = value.to(torch.float32) / 255
        return value

    def __getitem__(self, idx: int) -> dict:
        idx = int(idx)
        item = {key: self._value(key, idx) for key in self._columns}
        if self._delta_indices is not None:
            absolute = int(self._columns["index"][idx])
            start, end = int(self._episode_start[idx]), int(self._episode_end[idx])
            for key, deltas in self._delta_indices.items():
                wanted = torch.as_tensor([absolute + d for d in deltas])
                item[f"{key}_is_pad"] = (wanted < start) | (wanted >= end)
                rows = self._row_of[wanted.clamp(start, end - 1)]
                item[key] = self._value(key, rows)
        transforms = self._dataset.image_transforms
        if transforms is not None:
            for cam in self._dataset.meta.camera_keys:
                if cam not in self._dataset.meta.depth_keys:
                    item[cam] = transforms(item[cam])
        item["task"] = self._tasks[int(item["task_index"])]
        return item


def wrap_in_memory(dataset):
    """`InMemoryLeRobotDataset(dataset)` for a `LeRobotDataset`; anything else (None, a multi-dataset,
    a streaming one) is returned as is, with a warning for datasets left on disk."""
    if dataset is None or isinstance(dataset, InMemoryLeRobotDataset):
        return dataset
    if type(dataset) is not LeRobotDataset:
        logger.warning("%s is read from disk: only a LeRobotDataset is decoded into memory.", type(dataset))
        return dataset
    return InMemoryLeRobotDataset(dataset)

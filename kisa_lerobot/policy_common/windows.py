"""History windows gathered by frame index from columns held in memory (``--policy.window_loading=memory``).

Why: with ``delta_timestamps`` LeRobot's map-style dataset assembles every sample's window with one
Hugging Face ``datasets`` query per windowed key, which costs milliseconds per sample on a CPU,
many times the update of a small state-based policy. Those columns of a state-based dataset are a
few tens of MB, so this step loads them once into tensors (straight from the dataset's parquet
files) and gathers each batch's windows with one indexing operation per key. The dataset then
only has to yield the current frame (the policy config declares no delta indices in this mode), and
``lerobot-train``'s own sampler still shuffles uniformly over every frame.

The windows are LeRobot's: frame ``index + offset`` clamped to the sample's episode, and
``<key>_is_pad`` true where ``index + offset`` falls outside it (``DatasetReader._get_query_indices``;
tested frame by frame against ``LeRobotDataset(delta_timestamps=...)``).

The step saves no table. Training and ``--resume`` read it from ``dataset_root`` (recorded in the
step's config); at rollout batches carry no ``index`` and the step does nothing. A batch whose
current frame differs from the table's (a checkpoint's preprocessor fine-tuned on another
dataset) is refused with the fix, never silently given another dataset's history.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import ProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import ACTION

WINDOW_LOADINGS = ("memory", "delta_timestamps")


class WindowTableError(ValueError):
    """The in-memory window table cannot serve this batch (missing dataset, another dataset)."""


def _as_matrix(column: pa.ChunkedArray) -> np.ndarray:
    """A parquet column of fixed-length vectors (or scalars) as a float / int [N, D] array."""
    array = column.combine_chunks()
    if (
        pa.types.is_list(array.type)
        or pa.types.is_fixed_size_list(array.type)
        or pa.types.is_large_list(array.type)
    ):
        n = len(array)
        flat = pc.list_flatten(array).to_numpy(zero_copy_only=False)
        return flat.reshape(n, -1) if n else flat.reshape(0, 0)
    return array.to_numpy(zero_copy_only=False).reshape(-1, 1)


@dataclass
class WindowTable:
    """Per global frame index: the columns, and the first / one-past-last index of the frame's episode."""

    columns: dict[str, torch.Tensor]
    episode_from: torch.Tensor
    episode_to: torch.Tensor

    @property
    def num_frames(self) -> int:
        return int(self.episode_from.shape[0])

    def fingerprint(self) -> str:
        h = hashlib.sha256()
        h.update(self.episode_from.numpy().astype("<i8").tobytes())
        h.update(self.episode_to.numpy().astype("<i8").tobytes())
        for key in sorted(self.columns):
            h.update(key.encode())
            h.update(str(tuple(self.columns[key].shape)).encode())
        return h.hexdigest()[:16]


def load_window_table(root: str | Path, keys: list[str]) -> WindowTable:
    """The columns ``keys`` of the LeRobot v3 dataset at ``root``, read once from its parquet files."""
    files = sorted((Path(root) / "data").rglob("*.parquet"))
    if not files:
        raise WindowTableError(
            f"No parquet files under {Path(root) / 'data'}: --policy.window_loading=memory reads the dataset's "
            "columns from there. Is this a LeRobot v3 dataset? Otherwise use --policy.window_loading=delta_timestamps."
        )
    index, episode, parts = [], [], {k: [] for k in keys}
    for f in files:
        names = set(pq.read_schema(f).names)
        missing = [k for k in keys if k not in names]
        if missing:
            raise WindowTableError(f"{f} has no column(s) {missing}; the policy reads {keys}.")
        t = pq.read_table(f, columns=["index", "episode_index", *keys])
        index.append(t.column("index").to_numpy())
        episode.append(t.column("episode_index").to_numpy())
        for k in keys:
            parts[k].append(_as_matrix(t.column(k)))
    index, episode = np.concatenate(index).astype(np.int64), np.concatenate(episode).astype(np.int64)
    n = int(index.max()) + 1
    if len(np.unique(index)) != len(index) or n != len(index):
        raise WindowTableError(
            f"The dataset at {root} does not index its frames 0..{len(index) - 1} exactly once "
            f"(max index {n - 1}); rewrite it with LeRobot's dataset tools."
        )
    order = np.argsort(index)
    episode = episode[order]
    columns = {}
    for k in keys:
        values = np.concatenate(parts[k])[order]
        dtype = torch.float32 if np.issubdtype(values.dtype, np.floating) else torch.int64
        columns[k] = torch.from_numpy(np.ascontiguousarray(values)).to(dtype)
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    ends = np.r_[starts[1:], n]
    if len(np.unique(episode[starts])) != len(starts):
        raise WindowTableError(f"The episodes of the dataset at {root} are not contiguous in frame index.")
    lengths = ends - starts
    return WindowTable(
        columns,
        torch.from_numpy(np.repeat(starts, lengths)).long(),
        torch.from_numpy(np.repeat(ends, lengths)).long(),
    )


def gather_windows(
    table: WindowTable, index: torch.Tensor, offsets: list[int]
) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """Windows ``{key: [B, T, ...]}`` of frames ``index + offsets`` clamped to each frame's episode, and
    the padding mask [B, T] (True where ``index + offset`` is outside the episode), as LeRobot's."""
    idx = torch.as_tensor(index).long().cpu().reshape(-1)
    if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= table.num_frames):
        raise WindowTableError(
            f"Frame index {int(idx.max())} is outside the window table ({table.num_frames} frames)."
        )
    wanted = idx[:, None] + torch.tensor(list(offsets), dtype=torch.long)[None]
    lo, hi = table.episode_from[idx][:, None], table.episode_to[idx][:, None]
    pad = (wanted < lo) | (wanted >= hi)
    frames = torch.minimum(torch.maximum(wanted, lo), hi - 1)
    return {k: v[frames] for k, v in table.columns.items()}, pad


@ProcessorStepRegistry.register(name="kisa_history_windows")
@dataclass
class HistoryWindowStep(ProcessorStep):
    """Replaces each batch's current-frame ``keys`` ([B, D]) by their windows ([B, T, D]) and adds
    ``<key>_is_pad`` [B, T], gathered from the dataset at ``dataset_root`` by the batch's ``index``.
    The action's window has its own ``action_offsets`` when given (an action chunk reaches past the
    current frame), else the ``offsets`` of the others."""

    dataset_root: str | None = None
    keys: list[str] = field(default_factory=list)
    offsets: list[int] = field(default_factory=lambda: [0])
    fingerprint: str | None = None
    action_offsets: list[int] | None = None

    def __post_init__(self) -> None:
        self._table: WindowTable | None = None

    @classmethod
    def from_dataset(
        cls, dataset_meta, keys: list[str], offsets: list[int], action_offsets: list[int] | None = None
    ) -> HistoryWindowStep:
        step = cls(
            dataset_root=str(dataset_meta.root),
            keys=list(keys),
            offsets=list(offsets),
            action_offsets=None if action_offsets is None else list(action_offsets),
        )
        step.table  # load now: a bad dataset fails before training starts  # noqa: B018
        return step

    def _windows(self, index: torch.Tensor) -> dict[str, tuple[torch.Tensor, torch.Tensor, list[int]]]:
        """{key: (window [B, T, ...], padding [B, T], its offsets)}."""
        apart = [ACTION] if self.action_offsets is not None and ACTION in self.keys else []
        groups = [(self.offsets, [k for k in self.keys if k not in apart])]
        if apart:
            groups.append((self.action_offsets, apart))
        table, out = self.table, {}
        for offsets, keys in groups:
            part = WindowTable({k: table.columns[k] for k in keys}, table.episode_from, table.episode_to)
            windows, pad = gather_windows(part, index, offsets)
            out.update({k: (w, pad, offsets) for k, w in windows.items()})
        return out

    @property
    def table(self) -> WindowTable:
        if self._table is None:
            if self.dataset_root is None or not (Path(self.dataset_root) / "data").is_dir():
                raise WindowTableError(
                    f"This preprocessor gathers history windows from the dataset at {self.dataset_root}, which "
                    "is not there. Train with the dataset at that path, or with "
                    "--policy.window_loading=delta_timestamps (LeRobot's own windows)."
                )
            table = load_window_table(self.dataset_root, self.keys)
            if self.fingerprint not in (None, table.fingerprint()):
                raise WindowTableError(
                    f"The dataset at {self.dataset_root} changed since this preprocessor was built "
                    f"(fingerprint {table.fingerprint()} vs {self.fingerprint}); retrain, or use "
                    "--policy.window_loading=delta_timestamps."
                )
            self.fingerprint = table.fingerprint()
            self._table = table
        return self._table

    def __call__(self, transition):
        comp = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        if "index" not in comp or not self.keys:
            return transition  # rollout: no dataset frame to look up
        index = torch.as_tensor(comp["index"]).long().reshape(-1)
        obs = dict(transition.get(TransitionKey.OBSERVATION) or {})
        new_comp = dict(comp)
        new = dict(transition)
        for key, (window, pad, offsets) in self._windows(index).items():
            current = offsets.index(0) if 0 in offsets else None
            given = transition.get(TransitionKey.ACTION) if key == ACTION else obs.get(key)
            if current is not None and given is not None and given.shape == window[:, current].shape:
                if not torch.equal(given.detach().cpu().to(window.dtype), window[:, current]):
                    raise WindowTableError(
                        f"The batch's {key!r} is not the one of frame index in the dataset at "
                        f"{self.dataset_root}: this preprocessor was built for another dataset (fine-tuning a "
                        "checkpoint on a new one?). Use --policy.window_loading=delta_timestamps for that run."
                    )
            if key == ACTION:
                new[TransitionKey.ACTION] = window
            else:
                obs[key] = window
            new_comp[f"{key}_is_pad"] = pad
        new[TransitionKey.OBSERVATION] = obs
        new[TransitionKey.COMPLEMENTARY_DATA] = new_comp
        return new

    def get_config(self) -> dict[str, Any]:
        return {
            "dataset_root": self.dataset_root,
            "keys": list(self.keys),
            "offsets": list(self.offsets),
            "fingerprint": self.fingerprint,
            "action_offsets": None if self.action_offsets is None else list(self.action_offsets),
        }

    def transform_features(self, features):
        return features

"""Which frames of an episode go through the vision encoder, and how to map back.

The vision encoder is most of the cost of annotation, so episodes can be
subsampled: a fixed number of frames per episode (the paper resamples every video to 100, end
points included) or every `stride`-th frame. Either way the first and the last frame are always
encoded, because the last frame closes the last segment. Keyframes predicted on the sampled
timeline are mapped back to native frame indices with `to_native`; ground-truth keyframes are
mapped onto the sampled timeline with `to_sampled` (nearest sampled position).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kisa_lerobot.cli import UserError


class EmptyEpisodeError(UserError, ValueError):
    """An episode with no frames has nothing to encode or annotate."""


@dataclass(frozen=True)
class FrameSampling:
    """Frame subsampling rule; the default (both None) keeps every frame.

    stride: keep frames 0, stride, 2*stride, ... plus the last frame.
    num_frames: keep this many frames spread evenly over the episode, both end points included
        (fewer when the episode is shorter: indices are never repeated).
    """

    stride: int | None = None
    num_frames: int | None = None

    def __post_init__(self):
        if self.stride is not None and self.num_frames is not None:
            raise ValueError(
                f"FrameSampling takes stride OR num_frames, not both (got stride={self.stride}, "
                f"num_frames={self.num_frames})"
            )
        if self.stride is not None and (int(self.stride) != self.stride or self.stride < 1):
            raise ValueError(f"FrameSampling.stride must be an integer >= 1, got {self.stride!r}")
        if self.num_frames is not None and (int(self.num_frames) != self.num_frames or self.num_frames < 2):
            raise ValueError(
                f"FrameSampling.num_frames must be an integer >= 2 (first and last frame), got {self.num_frames!r}"
            )

    @property
    def id(self) -> str:
        """Stable short id used in cache keys: 'all', 'stride4', 'n100'."""
        if self.num_frames is not None:
            return f"n{self.num_frames}"
        if self.stride is not None and self.stride > 1:
            return f"stride{self.stride}"
        return "all"

    def sample_indices(self, length: int) -> np.ndarray:
        """Strictly increasing native frame indices (int64) to encode for an episode of `length`."""
        length = int(length)
        if length <= 0:
            raise EmptyEpisodeError(
                f"episode has {length} frames: nothing to sample. Remove empty episodes from the dataset."
            )
        if self.num_frames is not None:
            if length <= self.num_frames:
                return np.arange(length, dtype=np.int64)
            # spacing >= 1, so rounding keeps the positions distinct; 0 and length-1 are exact.
            return np.rint(np.linspace(0, length - 1, self.num_frames)).astype(np.int64)
        idx = np.arange(0, length, self.stride or 1, dtype=np.int64)
        if idx[-1] != length - 1:
            idx = np.append(idx, length - 1)
        return idx


def _check_indices(indices: np.ndarray) -> np.ndarray:
    indices = np.asarray(indices)
    if indices.ndim != 1 or indices.size == 0:
        raise ValueError(
            f"indices must be a non-empty 1-D array of sampled frame indices, got shape {indices.shape}"
        )
    if indices.size > 1 and not np.all(np.diff(indices) > 0):
        raise ValueError("indices must be strictly increasing (as returned by FrameSampling.sample_indices)")
    return indices.astype(np.int64)


def to_native(sampled_positions, indices: np.ndarray) -> np.ndarray:
    """Positions on the sampled timeline (0..len(indices)-1) -> native frame indices."""
    indices = _check_indices(indices)
    pos = np.asarray(sampled_positions, dtype=np.int64).reshape(-1)
    if pos.size and (pos.min() < 0 or pos.max() >= indices.size):
        raise IndexError(
            f"sampled positions must lie in [0, {indices.size - 1}], got min {pos.min()} max {pos.max()}"
        )
    return indices[pos]


def to_sampled(native_frames, indices: np.ndarray) -> np.ndarray:
    """Native frame indices -> nearest position on the sampled timeline (ties go to the earlier one)."""
    indices = _check_indices(indices)
    frames = np.asarray(native_frames, dtype=np.int64).reshape(-1)
    if frames.size and (frames.min() < 0 or frames.max() > indices[-1]):
        raise IndexError(
            f"native frames must lie in [0, {indices[-1]}] (the episode's last frame), "
            f"got min {frames.min()} max {frames.max()}"
        )
    right = np.clip(np.searchsorted(indices, frames, side="left"), 0, indices.size - 1)
    left = np.clip(right - 1, 0, indices.size - 1)
    take_left = (frames - indices[left]) <= (indices[right] - frames)
    return np.where(take_left, left, right).astype(np.int64)

"""UVD (Zhang et al., "Universal Visual Decomposer") with the official defaults.

Working backwards from the last frame as the goal ``g``: the distance ``d_t = ||e_t - e_g||_2`` for
``t <= g`` is smoothed by Nadaraya-Watson kernel regression with the kernel ``exp(-gamma (x_i - x)^2)``
(gamma 0.08); among its strict local maxima, from the latest backwards, the first ``x`` with
``g - x > min_interval`` and ``x > min_interval`` (18) becomes the new goal — the frame where the
previous subtask ended, because the distance to the current goal only starts falling once the current
subtask starts. Repeat until no such ``x``. Keyframes are the goals, ascending, ending at ``T - 1``.

``min_interval`` is in frames: on the paper's 100-frame protocol 18 frames are 18 % of a video, on
native 30 Hz frames they are 0.6 s. The official default is kept; scale it for other timelines.
UVD names no skills (segment skills are -1).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.signal import argrelextrema

from kisa_lerobot.model.inference import UNKNOWN, Segmentation


@dataclass
class UVDConfig:
    min_interval: int = 18
    gamma: float = 0.08
    normalize_curve: bool = False  # official "embed" default
    smooth: bool = True

    def to_dict(self) -> dict:
        return asdict(self)


def kernel_smooth(y: np.ndarray, gamma: float) -> np.ndarray:
    """Nadaraya-Watson regression of ``y`` on its frame index with an RBF kernel."""
    x = np.arange(len(y), dtype=np.float64)
    w = np.exp(-gamma * (x[:, None] - x[None, :]) ** 2)
    return w @ y / w.sum(axis=1)


def uvd_keyframes(embeddings, config: UVDConfig | None = None) -> np.ndarray:
    """int64 keyframes (ascending, last = T - 1) of one episode's frame embeddings [T, D]."""
    config = config or UVDConfig()
    e = np.asarray(embeddings, dtype=np.float64)
    if e.ndim != 2 or e.shape[0] < 1:
        raise ValueError(f"UVD needs embeddings [T, D] with T >= 1, got shape {e.shape}.")
    if not np.all(np.isfinite(e)):
        raise ValueError("UVD got non-finite embeddings; recompute the embedding cache.")
    goal = e.shape[0] - 1
    goals = [goal]
    mi = config.min_interval
    while goal > mi:
        d = np.linalg.norm(e[: goal + 1] - e[goal], axis=1)
        if config.normalize_curve and d[0] > 0:
            d = d / d[0]
        curve = kernel_smooth(d, config.gamma) if config.smooth else d
        maxima = argrelextrema(curve, np.greater)[0]
        new_goal = next((int(x) for x in maxima[::-1] if goal - x > mi and x > mi), None)
        if new_goal is None:
            break
        goal = new_goal
        goals.append(goal)
    return np.asarray(goals[::-1], dtype=np.int64)


def uvd_segment(embeddings, config: UVDConfig | None = None) -> Segmentation:
    kf = uvd_keyframes(embeddings, config)
    length = int(np.asarray(embeddings).shape[0])
    return Segmentation(length, kf, np.full(len(kf), UNKNOWN), np.zeros(length))

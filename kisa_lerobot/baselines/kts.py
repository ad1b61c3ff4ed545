"""KTS, kernel temporal segmentation (Potapov et al. 2014), as used by the paper's baseline.

Linear kernel ``K = X X^T`` over the frame embeddings (rows L2-normalised by default, so that the
kernel's diagonal is 1 and the official ``vmax = 1`` is in the kernel's units). For every number of
change points ``m <= max_change_points`` an exact dynamic programme minimises the total within-segment
scatter ``sum_i K_ii - sum_seg (1/|seg|) sum_{i,j in seg} K_ij``; the chosen ``m`` minimises
``scatter_m / N + (vmax * m / (2N)) * (log(N / m) + 1)``. (Our own DP rather than ruptures' KernelCPD
because KTS picks ``m`` by this penalty over the whole path of optimal costs, which needs them all.)

A change point is the first frame of a new segment; the keyframe (end of the previous subtask) is the
frame before it. The last frame closes the last segment. KTS names no skills (segment skills are -1).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kisa_lerobot.model.inference import UNKNOWN, Segmentation


@dataclass
class KTSConfig:
    max_change_points: int = 20
    vmax: float = 1.0
    normalize: bool = True

    def to_dict(self) -> dict:
        return asdict(self)


def segment_scatter(x: np.ndarray) -> np.ndarray:
    """[N+1, N+1] scatter of frames ``a..b-1`` at ``[a, b]`` (inf where ``b <= a``)."""
    k = x @ x.T
    n = len(x)
    s2 = np.zeros((n + 1, n + 1))
    s2[1:, 1:] = k.cumsum(0).cumsum(1)
    d = np.concatenate([[0.0], np.cumsum(np.diag(k))])
    a, b = np.arange(n + 1)[:, None], np.arange(n + 1)[None, :]
    block = s2[b, b] - s2[a, b] - s2[b, a] + s2[a, a]
    with np.errstate(divide="ignore", invalid="ignore"):
        scatter = (d[b] - d[a]) - block / (b - a)
    return np.where(b > a, scatter, np.inf)


def kts_change_points(embeddings, config: KTSConfig | None = None) -> np.ndarray:
    """Change points (first frames of segments 2..m+1), int64 ascending."""
    config = config or KTSConfig()
    x = np.asarray(embeddings, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"KTS needs embeddings [T, D] with T >= 2, got shape {x.shape}.")
    if not np.all(np.isfinite(x)):
        raise ValueError("KTS got non-finite embeddings; recompute the embedding cache.")
    if config.normalize:
        x = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    n = len(x)
    scatter = segment_scatter(x)
    max_m = min(config.max_change_points, n - 1)
    cost = np.empty((max_m + 1, n + 1))
    back = np.zeros((max_m + 1, n + 1), dtype=np.int64)
    cost[0] = scatter[0]
    for m in range(1, max_m + 1):
        total = cost[m - 1][:, None] + scatter  # [a, b]: best m-1 cuts of [0, a) + segment [a, b)
        back[m] = np.argmin(total, axis=0)
        cost[m] = total[back[m], np.arange(n + 1)]
    ms = np.arange(max_m + 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        penalty = np.where(ms > 0, config.vmax * ms / (2.0 * n) * (np.log(n / np.maximum(ms, 1)) + 1), 0.0)
    best = int(np.argmin(cost[:, n] / n + penalty))
    cps, end = [], n
    for m in range(best, 0, -1):
        end = int(back[m, end])
        cps.append(end)
    return np.asarray(cps[::-1], dtype=np.int64)


def kts_segment(embeddings, config: KTSConfig | None = None) -> Segmentation:
    length = int(np.asarray(embeddings).shape[0])
    cps = kts_change_points(embeddings, config)
    kf = np.concatenate([cps - 1, [length - 1]]).astype(np.int64)
    return Segmentation(length, kf, np.full(len(kf), UNKNOWN), np.zeros(length))

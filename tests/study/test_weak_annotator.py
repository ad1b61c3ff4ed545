"""The weak annotator (UVD keyframes + FT- segment skills) on trajectories through fixed waypoints,
where segment k always performs skill k: it must find the boundaries and name the skills."""

from __future__ import annotations

import numpy as np
import torch

from kisa_lerobot.baselines.ft import FTConfig
from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.pipeline.episodes import LabelledEpisode
from kisa_lerobot.study.weak import WeakAnnotator, WeakAnnotatorConfig

WAYPOINTS = np.linalg.qr(np.random.default_rng(0).normal(size=(12, 5)))[0].T * 5.0  # 5 orthogonal points


def _episode(index: int, lengths: list[int], seed: int):
    rng = np.random.default_rng(seed)
    parts, ends, t = [], [], 0
    for k, n in enumerate(lengths):
        p = np.linspace(0, 1, n + 1)[1:, None] if k else np.linspace(0, 1, n)[:, None]
        parts.append((1 - p) * WAYPOINTS[k] + p * WAYPOINTS[k + 1])
        t += len(p)
        ends.append(t - 1)
    x = np.concatenate(parts)
    x = x + 0.02 * rng.normal(size=x.shape)
    truth = EpisodeAnnotation.from_keyframes(index, len(x), ends, list(range(len(lengths))))
    return LabelledEpisode(index, np.arange(len(x)), torch.tensor(x, dtype=torch.float32), truth, []), ends


def test_weak_annotator_finds_boundaries_and_skills():
    torch.manual_seed(0)
    train = [
        _episode(i, lens, i)[0]
        for i, lens in enumerate(([30, 40, 35, 30], [40, 30, 30, 45], [35, 35, 40, 30]))
    ]
    text = torch.tensor(np.random.default_rng(1).normal(size=(4, 16)), dtype=torch.float32)
    cfg = WeakAnnotatorConfig(
        ft=FTConfig(width=32, dropout=0.0, lr=5e-3, steps=150, batch_frames=128, seed=0)
    )
    weak = WeakAnnotator.fit(train, text, library=None, config=cfg, progress=False)

    test, ends = _episode(7, [45, 40, 48, 42], seed=7)
    # annotate on a 2x subsampled timeline (segments >= 20 samples > UVD min_interval 18), mapped back
    idx = np.unique(np.concatenate([np.arange(0, test.length, 2), [test.length - 1]]))
    ann = weak.annotate_embeddings(test.embeddings[idx], idx, test.length, episode_index=7)
    assert ann.length == test.length and ann.keyframes[-1] == test.length - 1
    assert len(ann.keyframes) == len(ends) and np.all(np.abs(np.array(ann.keyframes) - ends) <= 4), (
        ann.keyframes
    )
    assert [s.skill for s in ann.segments] == [0, 1, 2, 3]

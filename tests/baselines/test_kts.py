"""KTS recovers the change points of piecewise-constant embeddings."""

import numpy as np
import pytest

from kisa_lerobot.baselines.kts import KTSConfig, kts_change_points, kts_segment, segment_scatter


def _clusters(seg_lens, dim=16, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(len(seg_lens), dim))
    x = np.concatenate([np.repeat(c[None], n, 0) for c, n in zip(centers, seg_lens, strict=True)])
    return x + noise * rng.normal(size=x.shape), np.cumsum(seg_lens) - 1


def test_scatter_matches_definition():
    x = np.random.default_rng(1).normal(size=(6, 3))
    s = segment_scatter(x)
    seg = x[1:4]
    assert s[1, 4] == pytest.approx(((seg - seg.mean(0)) ** 2).sum())
    assert np.isinf(s[3, 3])


def test_kts_recovers_boundaries_and_penalty_controls_count():
    x, ends = _clusters([30, 22, 41, 17, 25])
    seg = kts_segment(x)
    assert seg.keyframes.tolist() == ends.tolist()
    assert seg.segment_skills.tolist() == [-1] * 5
    # A huge penalty leaves no change point; one segment closes at the last frame.
    assert kts_change_points(x, KTSConfig(vmax=1e6)).size == 0
    with pytest.raises(ValueError, match="T >= 2"):
        kts_change_points(np.zeros((1, 3)))

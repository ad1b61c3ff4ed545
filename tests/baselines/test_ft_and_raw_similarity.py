"""FT- learns frame-level skills; raw similarity segments an aligned embedding space."""

import numpy as np
import pytest
import torch

from kisa_lerobot.baselines.ft import FrameAligner, FTConfig
from kisa_lerobot.baselines.raw_similarity import raw_similarity_segment
from kisa_lerobot.model.inference import PeakConfig


def _episodes(num, seed, skills=4, dim=10, seg=(12, 20)):
    proto = torch.Generator().manual_seed(5)
    centers = torch.randn(skills, dim, generator=proto)
    g = torch.Generator().manual_seed(seed)
    frames, labels, ends = [], [], []
    for _ in range(num):
        order = torch.randperm(skills, generator=g)[:3].tolist()
        lens = torch.randint(seg[0], seg[1], (3,), generator=g).tolist()
        frames.append(
            torch.cat(
                [
                    centers[s] + 0.3 * torch.randn(n, dim, generator=g)
                    for s, n in zip(order, lens, strict=True)
                ]
            )
        )
        labels.append(torch.cat([torch.full((n,), s) for s, n in zip(order, lens, strict=True)]))
        ends.append(np.cumsum(lens) - 1)
    return frames, labels, ends


def test_ft_minus_learns_frame_level_skills():
    frames, labels, _ = _episodes(8, seed=0)
    test_frames, test_labels, _ = _episodes(3, seed=1)
    text = torch.randn(4, 6, generator=torch.Generator().manual_seed(2))
    ft = FrameAligner(10, 6, FTConfig(width=32, lr=3e-3, steps=150, batch_frames=64, dropout=0.0))
    losses = ft.fit(frames, labels, text, progress=False)
    assert np.mean(losses[-10:]) < 0.3 * np.mean(losses[:10])
    # Per-frame skills are what FT- learns; its confidence curve is flat within a segment (no monotonic
    # loss, no history), which is why its keyframes are poor: the paper's point, not tested as a target.
    t = torch.nn.functional.normalize(text, dim=-1)
    frame_acc = np.mean(
        [
            ((ft.embed(f) @ t.T).argmax(1) == y).float().mean().item()
            for f, y in zip(test_frames, test_labels, strict=True)
        ]
    )
    assert frame_acc > 0.95
    seg = ft.predict(test_frames[0], text, PeakConfig(distance=5, prominence=0.3))
    assert seg.keyframes[-1] == len(test_frames[0]) - 1 and seg.frame_skills().shape == (len(test_frames[0]),)
    with pytest.raises(ValueError, match="library"):
        ft.fit(frames[:1], [labels[0] + 10], text, progress=False)


def test_raw_similarity_on_an_aligned_space():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(8, 4)))
    text = q[:, :3].T  # three skills
    other = q[:, 3]
    ends, frames, start = [14, 39, 59], [], 0
    for e, s in zip(ends, [2, 0, 1], strict=True):
        p = np.linspace(0.1, 1, e - start + 1)[:, None]
        frames.append(p * text[s] + np.sqrt(1 - p**2) * other)
        start = e + 1
    x = np.concatenate(frames)
    seg = raw_similarity_segment(x, text, PeakConfig(distance=5, prominence=0.1), aligned=True)
    assert seg.keyframes.tolist() == ends and seg.segment_skills.tolist() == [2, 0, 1]
    with pytest.raises(ValueError, match="aligned image-text backbone"):
        raw_similarity_segment(x, text, PeakConfig(), aligned=False)
    with pytest.raises(ValueError, match="share a space"):
        raw_similarity_segment(x, text[:, :5], PeakConfig(), aligned=True)

"""Confidence, peak picking and per-segment skills on hand-made curves."""

import numpy as np
import pytest
import torch

from kisa_lerobot.model.inference import (
    PeakConfig,
    Segmentation,
    annotate_embeddings,
    close_keyframes,
    confidence_and_skills,
    find_keyframes,
    segment_episode,
    segments_from_keyframes,
)
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule


def _sawtooth(ends, length, seed=0):
    rng = np.random.default_rng(seed)
    f = np.zeros(length)
    start = 0
    for e in ends:
        f[start : e + 1] = 0.2 + 0.7 * np.arange(e + 1 - start) / max(1, e - start)
        start = e + 1
    return f + rng.normal(0, 0.01, length)


def test_confidence_is_max_cosine():
    f, sim = confidence_and_skills(torch.tensor([[1.0, 0], [0, 1], [1, 1]]), torch.tensor([[1.0, 0], [0, 2]]))
    np.testing.assert_allclose(sim, [[1, 0], [0, 1], [2**-0.5, 2**-0.5]], atol=1e-6)
    np.testing.assert_allclose(f, [1, 1, 2**-0.5], atol=1e-6)
    with pytest.raises(ValueError, match="dimension"):
        confidence_and_skills(torch.zeros(3, 2), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="NaN"):
        confidence_and_skills(torch.tensor([[float("nan"), 0.0]]), torch.ones(1, 2))


def test_peaks_of_sawtooth_and_closing_frame():
    f = _sawtooth([19, 44, 79], 80)
    peaks = find_keyframes(f, PeakConfig(distance=5, prominence=0.2))
    assert peaks.tolist() == [19, 44]  # the last frame is an edge, never a peak
    assert close_keyframes(peaks, 80, tail=5).tolist() == [19, 44, 79]
    assert close_keyframes(np.array([19, 77]), 80, tail=5).tolist() == [19, 79]
    # Smoothing a sawtooth pulls its peak earlier by about a sigma; a high prominence suppresses peaks.
    smooth = find_keyframes(f, PeakConfig(distance=5, prominence=0.1, smoothing=1.0))
    assert np.all((smooth <= np.array([19, 44])) & (smooth >= np.array([17, 42])))
    assert find_keyframes(f, PeakConfig(prominence=0.9)).size == 0


def test_segment_skills_mean_keyframe_and_unknown():
    sim = np.full((10, 3), 0.1)
    sim[0:4, 2] = 0.9
    sim[4:10, 0] = 0.5
    sim[9] = [0.1, 0.8, 0.1]  # the keyframe alone prefers skill 1
    seg = segments_from_keyframes(np.array([3]), sim, 10)
    assert seg.keyframes.tolist() == [3, 9] and seg.segment_skills.tolist() == [2, 0]
    assert seg.frame_skills().tolist() == [2] * 4 + [0] * 6
    assert seg.segment_bounds() == [(0, 3), (4, 9)]
    assert segments_from_keyframes(
        np.array([3]), sim, 10, segment_skill="keyframe"
    ).segment_skills.tolist() == [2, 1]
    assert segments_from_keyframes(np.array([3]), sim, 10, unknown_floor=0.6).segment_skills.tolist() == [
        2,
        -1,
    ]
    with pytest.raises(ValueError, match="end at the last frame"):
        Segmentation(10, np.array([3]), np.array([0]), np.zeros(10))


def test_segmentation_converts_to_the_shared_annotation():
    sim = np.zeros((12, 2))
    sim[:5, 1], sim[5:, 0] = 1.0, 1.0
    ann = segments_from_keyframes(np.array([4]), sim, 12).to_annotation(episode_index=7)
    assert ann.episode_index == 7 and ann.keyframes.tolist() == [4, 11]
    assert [(s.start, s.end, s.skill) for s in ann.segments] == [(0, 4, 1), (5, 11, 0)]
    assert ann.confidence.shape == (12,)


def test_annotate_embeddings_one_pass_matches_segment_episode():
    torch.manual_seed(0)
    module = TemporalModule(TemporalConfig(input_dim=8, text_dim=6, width=16, num_heads=2, num_layers=1))
    frames, text = torch.randn(30, 8), torch.randn(4, 6)
    seg = annotate_embeddings(module, frames, text, PeakConfig(distance=3, prominence=0.0))
    assert module.training  # mode restored
    module.eval()
    with torch.no_grad():
        ref = segment_episode(module(frames[None])[0], text, PeakConfig(distance=3, prominence=0.0))
    assert seg.keyframes.tolist() == ref.keyframes.tolist()
    assert seg.segment_skills.tolist() == ref.segment_skills.tolist()
    with pytest.raises(ValueError, match="at least 2 frames"):
        annotate_embeddings(module, frames[:1], text, PeakConfig())

"""The KISA loss terms: exact targets, re-encoded negatives, flags, determinism."""

import math

import pytest
import torch
import torch.nn.functional as F
from synthetic_episodes import make_batch, text_library

from kisa_lerobot.model.batch import EpisodeBatch
from kisa_lerobot.model.losses import LossConfig, _sample_anchors, kisa_loss, monotonic_targets
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule


def _module(temporal=True, seed=0):
    torch.manual_seed(seed)
    cfg = TemporalConfig(
        input_dim=16, text_dim=12, num_layers=1, num_heads=2, width=16, dropout=0.0, temporal=temporal
    )
    return TemporalModule(cfg)


def test_batch_layout_and_bad_segments():
    frames = [torch.randn(5, 3), torch.randn(3, 3)]
    b = EpisodeBatch.from_episodes(frames, [[(0, 1, 2), (2, 4, 0)], [(0, 2, 1)]], [4, 9])
    assert b.frames.shape == (2, 5, 3) and b.lengths.tolist() == [5, 3]
    assert b.segment_id.tolist() == [[0, 0, 1, 1, 1], [0, 0, 0, -1, -1]]
    assert b.segment_start.tolist() == [[0, 0, 2, 2, 2], [0, 0, 0, -1, -1]]
    assert b.segment_end.tolist() == [[1, 1, 4, 4, 4], [2, 2, 2, -1, -1]]
    assert b.padding_mask.tolist() == [[False] * 5, [False] * 3 + [True] * 2]
    with pytest.raises(ValueError, match="cover frames"):
        EpisodeBatch.from_episodes([torch.randn(5, 3)], [[(0, 2, 0)]])
    with pytest.raises(ValueError, match="contiguous"):
        EpisodeBatch.from_episodes([torch.randn(5, 3)], [[(0, 2, 0), (4, 4, 1)]])
    with pytest.raises(ValueError, match="non-finite"):
        EpisodeBatch.from_episodes([torch.full((3, 2), float("nan"))], [[(0, 2, 0)]])


def test_monotonic_targets_are_per_true_segment_min_max():
    # Segment [0, 2] ends at e2; segment [3, 4] ends at e1. Cosines to the terminal frame are exact.
    x = torch.tensor([[1.0, 0], [1, 1], [0, 1], [0, 1], [1, 0]])
    b = EpisodeBatch.from_episodes([x], [[(0, 2, 0), (3, 4, 1)]])
    c0 = torch.tensor([0.0, 2**-0.5, 1.0])  # cos to [0, 1]
    expected = torch.cat([(c0 - c0.min()) / (c0.max() - c0.min()), torch.tensor([0.0, 1.0])])
    torch.testing.assert_close(monotonic_targets(b)[0], expected)
    # A constant segment gets target 1 (its frames are all "at" the keyframe).
    b = EpisodeBatch.from_episodes([torch.ones(4, 2)], [[(0, 3, 0)]])
    assert monotonic_targets(b)[0].tolist() == [1.0, 1.0, 1.0, 1.0]


def test_all_terms_finite_deterministic_and_differentiable():
    m, batch, text = _module(), make_batch(4, seed=1), text_library()
    cfg = LossConfig(anchors_per_episode=4, history_negatives=3)
    out1 = kisa_loss(m, batch, text, cfg, torch.Generator().manual_seed(5))
    out2 = kisa_loss(m, batch, text, cfg, torch.Generator().manual_seed(5))
    assert set(out1) == {
        "loss",
        "contrastive",
        "skill_nce",
        "history_nce",
        "reversal_nce",
        "monotonic",
        "skill_accuracy",
    }
    for k in out1:
        assert torch.isfinite(out1[k]) and torch.equal(out1[k], out2[k]), k
    expected = out1["skill_nce"] + out1["history_nce"] + out1["reversal_nce"]
    torch.testing.assert_close(out1["contrastive"], expected)
    torch.testing.assert_close(out1["loss"], expected + 0.1 * out1["monotonic"])
    out1["loss"].backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in m.parameters() if p.requires_grad)
    assert m.input_proj.weight.grad.abs().sum() > 0


def test_history_negatives_are_the_current_frame_re_encoded():
    # A per-frame module cannot see history: every re-encoded negative equals the positive exactly,
    # so each anchor's history InfoNCE with one negative is log(2). A causal module can tell them apart.
    batch, text = make_batch(4, seed=2), text_library()
    cfg = LossConfig(
        history_negatives=1, use_reversal_negatives=False, use_skill_negatives=False, use_monotonic=False
    )
    out = kisa_loss(_module(temporal=False), batch, text, cfg, torch.Generator().manual_seed(0))
    assert out["history_nce"].item() == pytest.approx(math.log(2), abs=1e-5)
    out = kisa_loss(_module(temporal=True), batch, text, cfg, torch.Generator().manual_seed(0))
    assert abs(out["history_nce"].item() - math.log(2)) > 1e-3


def test_reversal_negative_matches_manual_re_encoding():
    m, batch, text = _module(), make_batch(3, seed=3), text_library()
    m.eval()
    cfg = LossConfig(
        anchors_per_episode=5, use_history_negatives=False, use_skill_negatives=False, use_monotonic=False
    )
    out = kisa_loss(m, batch, text, cfg, torch.Generator().manual_seed(9))
    rows, cols = _sample_anchors(batch, 5, torch.Generator().manual_seed(9))
    t = F.normalize(text, dim=-1)
    terms = []
    with torch.no_grad():
        for b, i in zip(rows.tolist(), cols.tolist(), strict=True):
            s = int(batch.segment_start[b, i])
            if i == s:
                continue
            n = int(batch.lengths[b])
            x = batch.frames[b, :n]
            pos = F.normalize(m(x[None])[0, i], dim=0) @ t[batch.skill_index[b, i]]
            rev = torch.cat([x[:s], x[s : i + 1].flip(0)])
            neg = F.normalize(m(rev[None])[0, -1], dim=0) @ t[batch.skill_index[b, i]]
            terms.append(-torch.log_softmax(torch.stack([pos, neg]) / 0.1, 0)[0])
    torch.testing.assert_close(out["reversal_nce"], torch.stack(terms).mean(), rtol=1e-4, atol=1e-5)


def test_flags_and_batch_skill_negatives():
    m, batch, text = _module(), make_batch(3, seed=4, num_skills=5), text_library(num_skills=8)
    ablated = kisa_loss(
        m, batch, text, LossConfig(use_monotonic=False, use_history_negatives=False), torch.Generator()
    )
    assert "monotonic" not in ablated and "history_nce" not in ablated and "reversal_nce" in ablated
    # Skills 5..7 appear in no episode: the "batch" variant leaves them (and this episode's own skills)
    # out of the denominator, so its InfoNCE is strictly smaller on the same anchors.
    base = dict(use_monotonic=False, use_history_negatives=False, use_reversal_negatives=False)
    lib = kisa_loss(m, batch, text, LossConfig(**base), torch.Generator().manual_seed(1))
    bat = kisa_loss(
        m, batch, text, LossConfig(**base, skill_negatives="batch"), torch.Generator().manual_seed(1)
    )
    assert bat["skill_nce"] < lib["skill_nce"]
    with pytest.raises(ValueError, match="every loss term"):
        LossConfig(
            use_monotonic=False,
            use_history_negatives=False,
            use_reversal_negatives=False,
            use_skill_negatives=False,
        )
    with pytest.raises(ValueError, match="same skill library"):
        kisa_loss(m, batch, text[:2], LossConfig(), torch.Generator())


def test_single_single_segment_episode_keeps_stable_keys_and_accepts_annotation_segments():
    from kisa_lerobot.data.annotation import Segment

    frames = torch.randn(12, 16, generator=torch.Generator().manual_seed(0))
    batch = EpisodeBatch.from_episodes([frames], [[Segment(0, 11, 3)]], [5])
    out = kisa_loss(_module(), batch, text_library(), LossConfig(), torch.Generator().manual_seed(0))
    # No other demonstration and no other segment: no history negative exists, the term is 0.
    assert out["history_nce"].item() == 0.0
    assert out["reversal_nce"].item() > 0 and torch.isfinite(out["loss"])


def test_history_splice_candidates_follow_the_documented_rules():
    from kisa_lerobot.model.losses import _history_specs

    frames = [torch.randn(12, 4), torch.randn(10, 4)]
    segs = [[(0, 3, 0), (4, 7, 1), (8, 11, 2)], [(0, 5, 1), (6, 9, 3)]]
    batch = EpisodeBatch.from_episodes(frames, segs, [0, 1])
    rows, cols = torch.tensor([0, 1, 0, 0]), torch.tensor([9, 2, 0, 5])
    specs = _history_specs(batch, rows, cols, max_neg=10, generator=torch.Generator())
    # (0, 9), skill 2 in segment 2: episode 1's first 9 frames (skill 3 at frame 8); own segment 0.
    assert specs[0] == [(1, 9), (0, 4)]
    # (1, 2), skill 1: episode 0's first 2 frames (skill 0); own segment 1 (skill 3) up to its end.
    assert specs[1] == [(0, 2), (1, 10)]
    # (0, 0): no history to borrow from another demo; own later segments 1 and 2.
    assert specs[2] == [(0, 8), (0, 12)]
    # (0, 5), skill 1 in segment 1: episode 1 at frame 4 also does skill 1 (excluded, not a negative);
    # segment 0 is the one just before (excluded); segment 2 (skill 2) qualifies.
    assert specs[3] == [(0, 12)]

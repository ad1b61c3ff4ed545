"""Causality, length generalisation and padding invariance of the temporal module."""

import pytest
import torch

from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule


def _module(temporal: bool = True, seed: int = 0, motion: bool = False, state_dim: int = 0) -> TemporalModule:
    torch.manual_seed(seed)
    cfg = TemporalConfig(
        input_dim=24,
        text_dim=16,
        num_layers=2,
        num_heads=4,
        width=32,
        temporal=temporal,
        motion=motion,
        state_dim=state_dim,
    )
    m = TemporalModule(cfg)
    if state_dim:  # a robot-state stream with its own scale
        m.set_state_stats(torch.linspace(-1, 1, state_dim), torch.linspace(0.5, 2, state_dim))
    return m.eval()


STREAMS = [(False, 0), (True, 0), (False, 5), (True, 5)]  # (motion, state features)


@pytest.mark.parametrize("motion, state_dim", STREAMS)
def test_future_frames_do_not_change_earlier_outputs_bitwise(motion, state_dim):
    m = _module(motion=motion, state_dim=state_dim)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(3, 40, 24 + state_dim, generator=g)
    cut = 17
    y = x.clone()
    y[:, cut + 1 :] = torch.randn(3, 40 - cut - 1, 24 + state_dim, generator=g) * 5
    with torch.no_grad():
        vx, vy = m(x), m(y)
    assert torch.equal(vx[:, : cut + 1], vy[:, : cut + 1])
    # The perturbation is real: later outputs do change.
    assert (vx[:, cut + 1 :] - vy[:, cut + 1 :]).abs().max() > 1e-3


def test_gradient_of_v_i_is_zero_for_later_frames_and_nonzero_for_earlier():
    m = _module()
    x = torch.randn(1, 30, 24, generator=torch.Generator().manual_seed(2), requires_grad=True)
    i = 11
    m(x)[0, i].sum().backward()
    grad = x.grad[0].abs().sum(dim=-1)
    assert torch.all(grad[i + 1 :] == 0)
    assert torch.all(grad[: i + 1] > 0)


def test_long_episode_works_and_is_finite():
    m = _module()
    x = torch.randn(1, 2500, 24, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        v = m(x)
    assert v.shape == (1, 2500, 16) and torch.isfinite(v).all()
    # Positions are distinguishable far beyond any training length: identical frames get different v.
    same = torch.zeros(1, 2500, 24)
    with torch.no_grad():
        vs = m(same)[0]
    assert (vs[2400] - vs[2499]).abs().max() > 1e-4


def test_padding_does_not_change_valid_outputs():
    m = _module()
    g = torch.Generator().manual_seed(4)
    a, b = torch.randn(25, 24, generator=g), torch.randn(9, 24, generator=g)
    x = torch.zeros(2, 25, 24)
    x[0], x[1, :9] = a, b
    x[1, 9:] = 1e3  # garbage in padding must not leak
    pad = torch.arange(25)[None] >= torch.tensor([25, 9])[:, None]
    with torch.no_grad():
        v = m(x, pad)
        va, vb = m(a[None])[0], m(b[None])[0]
    torch.testing.assert_close(v[0], va, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(v[1, :9], vb, rtol=1e-5, atol=1e-5)
    assert torch.all(v[1, 9:] == 0)


def test_no_temporal_variant_is_per_frame():
    m = _module(temporal=False)
    x = torch.randn(2, 12, 24, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        v = m(x)
        v_single = m(x[:, 4:5])
    torch.testing.assert_close(v[:, 4:5], v_single, rtol=1e-5, atol=1e-5)


def test_bad_inputs_raise_clear_errors():
    m = _module()
    with pytest.raises(ValueError, match="frame embeddings"):
        m(torch.zeros(1, 5, 7))
    with pytest.raises(ValueError, match="right-padded"):
        m(torch.zeros(1, 5, 24), torch.tensor([[True, False, False, False, False]]))
    with pytest.raises(ValueError, match="divisible"):
        TemporalConfig(input_dim=4, width=30, num_heads=4)
    paper = TemporalConfig.paper(input_dim=1280)
    assert (paper.num_layers, paper.num_heads, paper.width) == (6, 8, 1024)


@pytest.mark.parametrize("motion, state_dim", STREAMS)
def test_extend_equals_forward_on_the_spliced_sequence(motion, state_dim):
    """With ``motion`` the first appended frame's change is taken from the prefix's last frame (the
    state stream's too)."""
    m = _module(motion=motion, state_dim=state_dim)
    g = torch.Generator().manual_seed(6)
    x = torch.randn(3, 20, 24 + state_dim, generator=g)
    new = torch.randn(3, 4, 24 + state_dim, generator=g)
    rows, prefix = torch.tensor([2, 0, 2]), torch.tensor([7, 0, 20])
    with torch.no_grad():
        _, cache = m.forward_with_cache(x)
        ext = m.extend(cache, rows, prefix, new)
        for j in range(3):
            spliced = torch.cat([x[rows[j], : prefix[j]], new[j]])[None]
            torch.testing.assert_close(ext[j], m(spliced)[0, prefix[j] :], rtol=1e-4, atol=1e-5)


def test_the_state_stream_changes_the_output_and_is_normalised():
    m = _module(state_dim=5)
    g = torch.Generator().manual_seed(7)
    x = torch.randn(1, 12, 29, generator=g)
    y = x.clone()
    y[..., 24:] += 3.0
    with torch.no_grad():
        assert (m(x) - m(y)).abs().max() > 1e-3  # the state reaches the output
        m.set_state_stats(torch.zeros(5) + 3.0, torch.ones(5))
        z = x.clone()
        z[..., 24:] += 3.0  # shifted by exactly the new mean: the same normalised input as before
        shifted = m(z)
        m.set_state_stats(torch.zeros(5), torch.ones(5))
        torch.testing.assert_close(shifted, m(x), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match=r"\[B, T, 24 \+ 5 state features\]"):
        m(torch.zeros(1, 3, 24))


def test_centred_frames_cancel_a_look_that_shifts_the_whole_episode():
    """With center_frames (bidirectional only) an offset added to every frame of an episode, as a
    new lighting would, leaves the outputs unchanged, padded or not; without it they move."""
    torch.manual_seed(0)
    kw = dict(input_dim=24, text_dim=16, num_layers=1, num_heads=4, width=32, motion=True, causal=False)
    centred = TemporalModule(TemporalConfig(**kw, center_frames=True)).eval()
    torch.manual_seed(0)
    plain = TemporalModule(TemporalConfig(**kw)).eval()
    g = torch.Generator().manual_seed(5)
    a, b = torch.randn(20, 24, generator=g), torch.randn(7, 24, generator=g)
    shift = 2.0 * torch.randn(24, generator=g)
    x = torch.zeros(2, 20, 24)
    x[0], x[1, :7], x[1, 7:] = a, b, 1e3  # garbage in the padding must not enter the mean
    pad = torch.arange(20)[None] >= torch.tensor([20, 7])[:, None]
    with torch.no_grad():
        v, moved = centred(x, pad), centred(torch.stack([a + shift, x[1]]), pad)
        torch.testing.assert_close(v[0], moved[0], rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(v[1, :7], centred((b + shift)[None])[0], rtol=1e-4, atol=1e-4)
        assert (plain(a[None]) - plain((a + shift)[None])).abs().max() > 1e-2
    with pytest.raises(ValueError, match="center_frames"):
        TemporalConfig(input_dim=24, center_frames=True)

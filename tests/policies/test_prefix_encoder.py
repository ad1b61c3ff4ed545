"""The skill predictor's prefix-aware encoder equals one pass over [prefix; tokens] with the block mask."""

import pytest
import torch

from kisa_lerobot.policy_common.transformer import causal_encoder, encode_after_prefix


def _joint(encoder, prefix, prefix_pad, tokens, tokens_pad):
    p, t = prefix.shape[1], tokens.shape[1]
    n = p + t
    blocked = torch.zeros(n, n, dtype=torch.bool)
    blocked[:p, p:] = True
    blocked[p:, p:] = torch.triu(torch.ones(t, t, dtype=torch.bool), 1)
    out = encoder(
        torch.cat([prefix, tokens], 1),
        mask=blocked,
        src_key_padding_mask=torch.cat([prefix_pad, tokens_pad], 1),
    )
    return out[:, p:]


@pytest.mark.parametrize("layers", [1, 2])
def test_matches_the_joint_pass_with_padding(layers):
    torch.manual_seed(layers)
    enc = causal_encoder(32, 4, layers, dropout=0.1).eval()
    prefix, tokens = torch.randn(5, 7, 32), torch.randn(5, 4, 32)
    prefix_pad = torch.zeros(5, 7, dtype=torch.bool)
    prefix_pad[1, 5:] = True  # a shorter instruction
    tokens_pad = torch.zeros(5, 4, dtype=torch.bool)
    tokens_pad[2, :2] = True  # history before the episode start
    with torch.no_grad():
        fast = encode_after_prefix(enc, prefix, prefix_pad, tokens, tokens_pad)
        slow = _joint(enc, prefix, prefix_pad, tokens, tokens_pad)
    assert fast.shape == (5, 4, 32)
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
    # token i must not read tokens after it
    changed = tokens.clone()
    changed[:, 3] += 1.0
    with torch.no_grad():
        again = encode_after_prefix(enc, prefix, prefix_pad, changed, tokens_pad)
    torch.testing.assert_close(again[:, :3], fast[:, :3])
    assert not torch.allclose(again[:, 3], fast[:, 3])


def test_gradients_match_the_joint_pass():
    torch.manual_seed(0)
    enc = causal_encoder(16, 2, 1, dropout=0.0).train()
    prefix, tokens = torch.randn(3, 6, 16), torch.randn(3, 5, 16)
    pads = torch.zeros(3, 6, dtype=torch.bool), torch.zeros(3, 5, dtype=torch.bool)
    grads = []
    for fn in (encode_after_prefix, _joint):
        enc.zero_grad()
        fn(enc, prefix, pads[0], tokens, pads[1]).square().sum().backward()
        grads.append([p.grad.clone() for p in enc.parameters()])
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def test_skill_predictor_reads_the_order_of_instruction_tokens():
    """Attention over a set of keys is order-blind; the instruction-token positions make the skill
    predictor tell "A, then B" from "B, then A" even when the token states are the same vectors."""
    from lerobot_policy_lisa.modeling_lisa import SkillPredictor

    from kisa_lerobot.policy_common.text import TEXT_DIM

    torch.manual_seed(0)
    predictor = SkillPredictor(8, 5, context_length=4, d_model=32, n_heads=4, n_layers=1, dropout=0.0).eval()
    text = torch.randn(1, 6, TEXT_DIM)
    swapped = text[:, [3, 4, 5, 0, 1, 2]]
    mask = torch.ones(1, 6, dtype=torch.bool)
    states, valid = torch.randn(1, 4, 8), torch.ones(1, 4, dtype=torch.bool)
    with torch.no_grad():
        a = predictor(text, mask, states, valid)
        b = predictor(swapped, mask, states, valid)
        predictor.embed_text_position.weight.zero_()  # without positions: the same output
        c = predictor(text, mask, states, valid)
        d = predictor(swapped, mask, states, valid)
    assert not torch.allclose(a, b, atol=1e-4)
    torch.testing.assert_close(c, d, atol=1e-5, rtol=1e-5)

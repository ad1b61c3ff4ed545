"""The state-only history window (``action_history=False``): causal over states, blind to actions."""

from __future__ import annotations

import torch

from kisa_lerobot.policy_common.transformer import DecisionTransformer


def _inputs(b=3, t=6, s=5, a=4, d=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(b, t, s, generator=g),
        torch.randn(b, t, a, generator=g),
        torch.randn(b, 1, d, generator=g),
        torch.ones(b, t, dtype=torch.bool),
    )


def test_state_only_window_ignores_actions_and_the_future():
    torch.manual_seed(0)
    model = DecisionTransformer(5, 4, 6, d_model=32, n_heads=4, n_layers=2, dropout=0.0, action_tokens=False)
    model.eval()
    states, actions, prefix, valid = _inputs()
    out = model(states, actions, prefix, valid)
    assert out.shape == (3, 6, 1, 4) and model.embed_action is None  # one action per state (chunks of 1)
    # other actions: identical predictions (no action tokens at all)
    assert torch.equal(out, model(states, torch.randn_like(actions), prefix, valid))
    # a later state changes no earlier prediction, but does change its own
    later = states.clone()
    later[:, 4] += 1.0
    moved = model(later, actions, prefix, valid)
    assert torch.allclose(moved[:, :4], out[:, :4], atol=1e-6)
    assert not torch.allclose(moved[:, 4], out[:, 4], atol=1e-4)


def test_interleaved_window_still_reads_past_actions():
    torch.manual_seed(0)
    model = DecisionTransformer(5, 4, 6, d_model=32, n_heads=4, n_layers=2, dropout=0.0)
    model.eval()
    states, actions, prefix, valid = _inputs()
    out = model(states, actions, prefix, valid)
    changed = actions.clone()
    changed[:, 2] += 1.0  # a_2 is visible from s_3 on, not before
    moved = model(states, changed, prefix, valid)
    assert torch.allclose(moved[:, :3], out[:, :3], atol=1e-6)
    assert not torch.allclose(moved[:, 3], out[:, 3], atol=1e-4)


def test_policies_build_and_act_without_action_tokens():
    from kisa_lerobot.study.rollout import untrained_policy

    for kind in ("lcbc", "lisa"):
        policy = untrained_policy(kind, action_history=False)
        assert policy.config.action_history is False
        batch = {
            "observation.state": torch.zeros(2, 8),
            "observation.environment_state": torch.zeros(2, 24),
            "task": ["open the drawer", "turn on the green led"],
        }
        assert policy.select_action(batch).shape == (2, 7)

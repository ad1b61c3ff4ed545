"""Skill discovery must beat a flat policy where a skill is what the history no longer shows.

Toy: every H frames (the skill horizon) a segment starts; its first frame carries a one-hot cue of
one of four behaviours, the other frames carry none, and the whole segment acts out that behaviour.
Both policies see a 2-frame window and one constant instruction. A flat policy (LCBC) can only tell
the behaviour in the first two frames of a segment; LISA's high level, trained at rollout's context
(the window ending at the decision frame, ``skill_context="rollout"``), sees the cue when it picks a
VQ code, and the code then holds for H steps. Judged closed-loop-free through ``select_action``, the
rollout path, on fresh segments.
"""

from __future__ import annotations

import torch
from lerobot_policy_lcbc import LCBCConfig, LCBCPolicy
from lerobot_policy_lisa import LISAConfig, LISAPolicy
from policy_toys import behaviour_actions, features_config, train_toy

H, T, FPS, SEGMENTS = 6, 2, 15.0, 4
INSTRUCTION = "do what the cue said"


def _episodes(b: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """States [b, L, 32], actions [b, L, 7] and behaviours [b, SEGMENTS] of b episodes of L = H * SEGMENTS."""
    kind = torch.randint(0, 4, (b, SEGMENTS), generator=g)
    per_frame = kind.repeat_interleave(H, dim=1)  # [b, L]
    length = H * SEGMENTS
    states = 0.1 * torch.randn(b, length, 32, generator=g)
    cue = torch.zeros(b, length, 4)
    cue[:, ::H] = torch.nn.functional.one_hot(kind, 4).float()
    states[..., :4] = cue
    actions = torch.stack([behaviour_actions(per_frame[:, i], 1, g)[:, 0] for i in range(length)], 1)
    return states, actions, kind


def _batch(policy, b: int, g: torch.Generator) -> dict:
    """Training windows of the policy's own offsets, ending at a random frame, padded before frame 0."""
    states, actions, _ = _episodes(b, g)
    offsets = torch.tensor(policy.config.window_offsets)
    frame = torch.randint(0, states.shape[1], (b,), generator=g)
    idx = frame[:, None] + offsets[None]
    pad = idx < 0
    idx = idx.clamp(min=0)
    rows = torch.arange(b)[:, None]
    return {
        "observation.state": states[rows, idx, :8],
        "observation.environment_state": states[rows, idx, 8:],
        "action": actions[rows, idx],
        "observation.state_is_pad": pad,
        "action_is_pad": pad,
        "task": [INSTRUCTION] * b,
        "timestamp": frame.float() / FPS,
    }


def _rollout_error(policy, g: torch.Generator, b: int = 64) -> float:
    """Mean squared action error of ``select_action`` over fresh episodes, frame by frame."""
    policy.eval()
    policy.reset()
    states, actions, _ = _episodes(b, g)
    err = []
    with torch.no_grad():
        for i in range(states.shape[1]):
            obs = {
                "observation.state": states[:, i, :8],
                "observation.environment_state": states[:, i, 8:],
                "task": [INSTRUCTION] * b,
            }
            err.append(((policy.select_action(obs) - actions[:, i]) ** 2).mean())
    return float(torch.stack(err).mean())


def test_vq_skill_discovery_beats_a_flat_policy_on_cued_segments():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    common = {"device": "cpu", "context_length": T, "d_model": 64, "dropout": 0.0, "action_history": False}
    lisa = LISAPolicy(
        features_config(
            LISAConfig(horizon=H, fps=FPS, skill_predictor_lr=1e-3, optimizer_lr=1e-3, num_codes=8, **common)
        )
    )
    lcbc = LCBCPolicy(features_config(LCBCConfig(optimizer_lr=1e-3, **common)))
    for policy in (lisa, lcbc):
        train_toy(policy, lambda p=policy: _batch(p, 64, g), steps=250)
    flat, skills = _rollout_error(lcbc, g), _rollout_error(lisa, g)
    # the flat policy cannot tell 4 of every 6 frames; LISA's held code can
    assert skills < 0.5 * flat, (skills, flat)

"""Rollout behaviour of ``select_action`` (what lerobot-eval calls every env step), without a dataset.

LISA keeps a skill for H steps per env row and restarts a row's history when its instruction
changes (the CALVIN protocol chains instructions inside one episode); an untrained VQ policy must
act too (lerobot-eval of a step-0 checkpoint).
"""

from __future__ import annotations

import torch
from lerobot_policy_lcbc import LCBCConfig, LCBCPolicy
from lerobot_policy_lisa import LISAConfig, LISAPolicy
from policy_toys import features_config


def _obs(b: int, tasks: list[str], g: torch.Generator) -> dict:
    return {
        "observation.state": torch.randn(b, 8, generator=g),
        "observation.environment_state": torch.randn(b, 24, generator=g),
        "task": tasks,
    }


def test_lisa_vq_holds_code_for_horizon_and_restarts_on_new_instruction():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    policy = LISAPolicy(features_config(LISAConfig(device="cpu", horizon=4, context_length=6))).eval()
    tasks = ["open the drawer", "turn on the led"]
    codes = []
    for step in range(9):
        if step == 6:
            tasks = ["open the drawer", "lift the blue block"]  # row 1 gets its next instruction
        action = policy.select_action(_obs(2, tasks, g))
        assert action.shape == (2, 7) and torch.isfinite(action).all()
        codes.append(policy.current_skills.clone())
    assert all(torch.equal(codes[i][0], codes[0][0]) for i in range(4))  # steps 0-3: one decision
    assert policy.history.steps.tolist() == [9, 3]  # row 1 restarted at step 6
    assert int(policy.history.valid[1].sum()) == 3 and int(policy.history.valid[0].sum()) == 6
    policy.reset()
    assert policy.history.states is None and policy.current_skills is None


def test_lisa_annotations_skill_history_and_lcbc_batch_size_change():
    g = torch.Generator().manual_seed(1)
    lisa = LISAPolicy(
        features_config(
            LISAConfig(device="cpu", skill_source="annotations", num_skills=3, horizon=2, context_length=4)
        )
    ).eval()
    for _ in range(5):
        lisa.select_action(_obs(3, ["open the drawer"] * 3, g))
    skills = lisa.history.extras["skill"]
    assert skills.shape == (3, 4) and skills.dtype == torch.long and ((0 <= skills) & (skills < 3)).all()

    lcbc = LCBCPolicy(features_config(LCBCConfig(device="cpu", context_length=3))).eval()
    assert lcbc.select_action(_obs(4, ["open the drawer"] * 4, g)).shape == (4, 7)
    assert lcbc.select_action(_obs(2, ["open the drawer"] * 2, g)).shape == (2, 7)  # last, smaller eval batch
    assert lcbc.history.states.shape == (2, 3, 8 + 24)

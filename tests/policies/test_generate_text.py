"""LISA's text head (LeRobot 0.6 ``PreTrainedPolicy.supports_text_generation`` / ``generate_text``, what
``lerobot-rollout --interactive`` shows and queries): the active skill as text, and the next subtask
the high level chooses for a goal, without changing what the next action depends on."""

from __future__ import annotations

import pytest
import torch
from lerobot_policy_lisa import LISAConfig, LISAPolicy
from policy_toys import INSTRUCTIONS, chain_batch, chain_policy, features_config, train_toy, window


def _obs(flag: float, task: str) -> dict:
    state = torch.zeros(1, 8)
    state[0, 0] = flag  # the toy's "first subtask done" flag: +1 before, -1 after
    return {"observation.state": state, "observation.environment_state": torch.zeros(1, 24), "task": [task]}


def test_generate_text_reports_the_active_skill_and_the_next_subtask():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    policy = chain_policy()
    policy.config.skill_texts = list(INSTRUCTIONS)
    train_toy(policy, lambda: chain_batch(32, window(policy), g)[0], steps=80)
    policy.eval()
    assert policy.supports_text_generation()
    goal = f"{INSTRUCTIONS[2]}, then {INSTRUCTIONS[3]}"

    assert policy.generate_text(_obs(1.0, goal)) == INSTRUCTIONS[2]  # before any action: what it would choose
    assert policy.history.states is None  # ... without starting a history
    for _ in range(2):
        policy.select_action(_obs(1.0, goal))
    states, steps, current = (
        policy.history.states.clone(),
        policy.history.steps.clone(),
        policy.current_skills,
    )
    assert policy.generate_text(_obs(1.0, goal)) == policy.skill_text(int(current[0])) == INSTRUCTIONS[2]

    # lerobot-rollout's autosteer: the next subtask for the goal, once the first is done
    query = {**_obs(-1.0, goal), "query_kind": "next_subtask", "query_text": goal}
    assert policy.generate_text(query) == INSTRUCTIONS[3]
    assert torch.equal(policy.history.states, states) and torch.equal(policy.history.steps, steps)
    assert torch.equal(policy.current_skills, current)


def test_vq_reports_its_code_and_refuses_next_subtask():
    cfg = features_config(LISAConfig(device="cpu", context_length=3, horizon=2))
    policy = LISAPolicy(cfg).eval()
    policy.select_action(_obs(1.0, INSTRUCTIONS[0]))
    assert policy.generate_text(_obs(1.0, INSTRUCTIONS[0])).startswith("skill code ")
    query = {**_obs(1.0, INSTRUCTIONS[0]), "query_kind": "next_subtask", "query_text": INSTRUCTIONS[0]}
    with pytest.raises(ValueError, match="skill_source=vq"):
        policy.generate_text(query)

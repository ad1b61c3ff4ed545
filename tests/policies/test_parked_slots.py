"""A parked vector-env slot (empty instruction, the chain queue is empty) must not stop a rollout."""

from __future__ import annotations

import numpy as np
import pytest
import torch


def test_parked_slot_gets_a_zero_action_and_its_policy_is_not_called():
    from kisa_lerobot.study.rollout import SlotPolicies, untrained_policy

    torch.manual_seed(0)
    live, parked = untrained_policy("lcbc", action_history=False), untrained_policy("lcbc")
    adapter = SlotPolicies([live, parked])
    rng = np.random.default_rng(0)
    obs = {
        "agent_pos": rng.normal(size=(2, 8)).astype(np.float32),
        "environment_state": rng.normal(size=(2, 24)).astype(np.float32),
    }
    actions = adapter.act(obs, ["open the drawer", ""])
    assert actions.shape == (2, 7) and np.all(actions[1] == 0) and np.any(actions[0] != 0)
    assert live.history.states is not None and parked.history.states is None  # never called
    # the live row is what the policy alone computes on its own row
    live.reset()
    alone = SlotPolicies([live]).act({k: v[:1] for k, v in obs.items()}, ["open the drawer"])
    assert np.allclose(alone[0], actions[0], atol=1e-6)
    assert np.all(SlotPolicies([parked]).act({k: v[1:] for k, v in obs.items()}, [""]) == 0)
    with pytest.raises(ValueError, match="non-empty instruction"):  # why parked slots must be skipped
        parked.select_action(
            {
                "observation.state": torch.zeros(1, 8),
                "observation.environment_state": torch.zeros(1, 24),
                "task": [""],
            }
        )

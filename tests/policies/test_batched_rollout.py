"""Batched rollouts: one policy forward per step for every env slot gives the actions of one policy per
slot (the unbatched reference), with slots restarting at different steps and parked slots.

- Protocol level: LISA (annotations, skills held for H steps) and LCBC under a schedule of single-row
  restarts, a parked slot and a slot whose instruction changes, against ``SlotPolicies`` built from
  the same weights.
- Evaluator level: CALVIN's protocol on real Playtable envs (no rendering) gives the same per-chain
  records and the same actions at every step.
"""

from __future__ import annotations

import numpy as np
import torch

from kisa_lerobot.sim.playtable.chain_policies import BatchedPolicyAdapter
from kisa_lerobot.study.rollout import SlotPolicies, untrained_policy

TASKS = ("open the drawer", "turn on the led", "push the button, then close the drawer")


def _twins(kind: str, n: int, **kw):
    torch.manual_seed(0)
    batched = untrained_policy(kind, **kw)
    slots = [untrained_policy(kind, **kw) for _ in range(n)]
    for p in slots:
        p.load_state_dict(batched.state_dict())
    return BatchedPolicyAdapter(batched), SlotPolicies(slots)


def _obs(g: np.random.Generator, b: int) -> dict:
    return {
        "agent_pos": g.normal(0, 0.1, (b, 8)).astype(np.float32),
        "environment_state": g.normal(0, 0.1, (b, 24)).astype(np.float32),
    }


def test_batched_actions_equal_per_slot_actions_with_restarts_and_parking():
    for kind, kw in (
        ("lisa", {"skill_source": "annotations", "num_skills": 4, "horizon": 3, "context_length": 4}),
        ("lcbc", {"context_length": 4}),
    ):
        batched, slots = _twins(kind, 3, **kw)
        g = np.random.default_rng(0)
        instructions = [TASKS[0], TASKS[1], TASKS[2]]
        for step in range(14):
            if step == 5:
                batched.reset([1]), slots.reset([1])  # slot 1 starts a new chain, same instruction
            if step == 7:
                instructions[2] = TASKS[0]  # slot 2's next instruction (chain mode: no reset)
            if step == 9:
                instructions[0] = ""  # slot 0 parked: queue empty
            obs = _obs(g, 3)
            a, b = batched.act(obs, instructions), slots.act(obs, instructions)
            assert a.shape == (3, 7) and np.allclose(a, b, atol=1e-5), (kind, step, np.abs(a - b).max())
            if step >= 9:
                assert np.all(a[0] == 0)


def test_evaluator_gives_the_same_records_and_actions_batched_or_per_slot():
    from kisa_lerobot.sim.playtable.chains import sample_chains
    from kisa_lerobot.sim.playtable.evaluation import evaluate, make_vec_env
    from kisa_lerobot.sim.playtable.tasks import task_set

    class Recorder:
        def __init__(self, inner):
            self.inner, self.actions = inner, []

        def reset(self, rows):
            self.inner.reset(rows)

        def act(self, obs, instructions):
            a = self.inner.act(obs, instructions)
            self.actions.append(a)
            return a

    chains = sample_chains(5, 3, 2, tasks=task_set("articulated"))
    kw = {"skill_source": "annotations", "num_skills": 4, "horizon": 3, "context_length": 4}
    recorders = [Recorder(p) for p in _twins("lisa", 2, **kw)]
    vec = make_vec_env(2, False, {"render": False}, 2, subtask_steps=12, instruction_mode="subtask")
    try:
        rb, rs = (evaluate(r, vec, chains, seed=7, progress=False) for r in recorders)
    finally:
        vec.close()
    assert [(c.subtasks_done, c.steps, c.seed) for c in rb.chains] == [
        (c.subtasks_done, c.steps, c.seed) for c in rs.chains
    ]
    assert rb.env_steps == rs.env_steps > 0
    ab, as_ = recorders[0].actions, recorders[1].actions
    assert len(ab) == len(as_) and all(np.allclose(x, y, atol=1e-5) for x, y in zip(ab, as_, strict=True))

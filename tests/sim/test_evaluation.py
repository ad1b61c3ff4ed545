"""CALVIN's evaluation protocol: the bookkeeping, and real batched rollouts on the MuJoCo env with
the scripted experts (an oracle) and a random policy."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kisa_lerobot.sim.playtable.chain_protocol import subtask_budget
from kisa_lerobot.sim.playtable.chains import chain_instruction, sample_chains
from kisa_lerobot.sim.playtable.evaluation import (
    ChainPolicy,
    ChainRecord,
    EvalConfig,
    ExpertPolicy,
    RandomPolicy,
    evaluate,
    make_vec_env,
    run,
    summarise,
)
from kisa_lerobot.sim.playtable.tasks import TASKS

NO_RENDER = {"render": False}


def test_budget_is_calvins_twelve_seconds():
    assert subtask_budget(30) == 360
    assert subtask_budget(15) == 180


def test_summarise_counts_like_calvin():
    tasks = ["open_drawer", "turn_on_led", "move_slider_left", "lift_red_block_table", "place_in_drawer"]
    recs = [ChainRecord({}, tasks, 0, done, 10) for done in (0, 1, 3, 5)]
    r = summarise(recs, 5, "subtask", 180)
    assert r.success_at == [0.75, 0.5, 0.5, 0.25, 0.25]
    assert r.avg_len == pytest.approx(9 / 4)
    # open_drawer attempted in all 4 chains, achieved in 3; the 4th task attempted twice (chains 3, 4).
    assert r.task_attempts["open_drawer"] == 4 and r.task_successes["open_drawer"] == 3
    assert r.task_attempts["turn_on_led"] == 3 and r.task_successes["turn_on_led"] == 2
    assert r.task_attempts["lift_red_block_table"] == 2 and r.task_successes["lift_red_block_table"] == 1
    assert r.task_attempts["place_in_drawer"] == 1 and r.task_successes["place_in_drawer"] == 1
    assert r.task_success_rate["open_drawer"] == 0.75
    assert "push_into_drawer" not in r.task_success_rate and r.env_steps == 40
    assert json.loads(r.to_json())["success_at"] == r.success_at


class Recorder:
    """Wraps a policy and records what the evaluator told it."""

    def __init__(self, inner: ChainPolicy, zero_after: int | None = None, vec=None):
        self.inner, self.zero_after, self.vec = inner, zero_after, vec
        self.resets: list[list[int]] = []
        self.instructions: list[list[str]] = []

    def reset(self, batch_indices):
        self.resets.append(list(batch_indices))
        self.inner.reset(batch_indices)

    def act(self, obs, instructions):
        self.instructions.append(list(instructions))
        a = self.inner.act(obs, instructions)
        if self.zero_after is not None:
            k = np.array(self.vec.get_attr("subtask_index"))
            a[k >= self.zero_after] = 0.0  # stop acting after `zero_after` subtasks: the next one fails
        return a


def test_random_policy_fails_and_bookkeeping_is_deterministic():
    chains = sample_chains(5, seed=4)
    vec = make_vec_env(2, use_async=False, env_kwargs=NO_RENDER, subtask_steps=20, instruction_mode="chain")
    try:
        rec = Recorder(RandomPolicy(0))
        a = evaluate(rec, vec, chains, seed=9, progress=False)
        b = evaluate(RandomPolicy(0), vec, chains, seed=9, progress=False)
    finally:
        vec.close()
    assert a.avg_len < 0.5 and a.success_at[-1] == 0.0
    assert a.chains == b.chains  # same chains, seeds and actions -> identical outcomes
    assert [c.tasks for c in a.chains] == [t for _, t in chains]
    for c in a.chains:
        if c.subtasks_done == 0:
            assert c.steps == 20  # a failed first subtask uses exactly its budget
    # Chain mode: the instruction is the whole chain, the policy is reset only when a chain starts.
    told = {s for step in rec.instructions for s in step}
    assert told <= {chain_instruction(t) for _, t in chains} | {""}
    assert sum(len(r) for r in rec.resets) == len(chains)


def test_expert_oracle_succeeds_on_async_workers():
    chains = sample_chains(4, seed=0)
    vec = make_vec_env(2, use_async=True, env_kwargs=NO_RENDER, instruction_mode="subtask")
    try:
        rec = Recorder(ExpertPolicy(vec))
        r = evaluate(rec, vec, chains, seed=0, progress=False)
    finally:
        vec.close()
    assert r.subtask_steps == 180
    assert r.success_at[0] >= 0.75 and r.success_at[-1] > 0.0, r.summary()
    # Subtask mode: the policy hears each subtask's instruction in turn and is reset at each one.
    told = {s for step in rec.instructions for s in step}
    assert told <= {TASKS[t].eval_instructions[0] for _, ch in chains for t in ch} | {""}
    assert sum(len(x) for x in rec.resets) == len(chains) + sum(min(c.subtasks_done, 4) for c in r.chains)


def test_chain_stops_at_first_failure():
    chains = sample_chains(2, seed=1)
    vec = make_vec_env(2, use_async=False, env_kwargs=NO_RENDER, subtask_steps=150)
    try:
        r = evaluate(Recorder(ExpertPolicy(vec), zero_after=1, vec=vec), vec, chains, seed=3, progress=False)
    finally:
        vec.close()
    # The expert does subtask 1, then the policy stands still: subtask 2 fails, 3-5 are never tried.
    assert [c.subtasks_done for c in r.chains] == [1, 1], r.summary()
    assert all(150 < c.steps <= 300 for c in r.chains)
    for _, ch in chains:
        assert r.task_attempts[ch[1]] >= 1 and r.task_successes[ch[0]] >= 1


def test_cli_config_runs_and_writes_json(tmp_path):
    out = tmp_path / "res.json"
    cfg = EvalConfig(
        policy="random",
        num_chains=2,
        num_envs=1,
        use_async=False,
        render=False,
        subtask_steps=5,
        output=str(out),
    )
    r = run(cfg)
    assert json.loads(out.read_text())["num_chains"] == 2 == r.num_chains
    with pytest.raises(ValueError, match="policy"):
        run(EvalConfig(policy="learned"))

"""Held-out instruction phrasings (CALVIN's training vs validation annotations) and the demo
generator's exclusion of the evaluation chains."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from kisa_lerobot.model.chain_alignment import parse_chain
from kisa_lerobot.policy_common.text import split_clauses
from kisa_lerobot.sim.playtable import chains as C
from kisa_lerobot.sim.playtable.demos import DemoConfig, draw_demo_chain, eval_chain_list
from kisa_lerobot.sim.playtable.tasks import TASKS, skill_index_of_task, skill_library, task_set

TRAIN = {p: name for name, t in TASKS.items() for p in t.instructions}
HELD_OUT = {p: name for name, t in TASKS.items() for p in t.eval_instructions}


def test_phrasings_are_split_and_never_mixed():
    every = [p for t in TASKS.values() for p in (*t.instructions, *t.eval_instructions)]
    assert len(every) == len(set(every)) == len(TRAIN) + len(HELD_OUT)  # each phrasing names one task
    for name, t in TASKS.items():
        assert len(t.instructions) >= 2 and len(t.eval_instructions) >= 1, name
        assert t.phrase("eval") == t.eval_instructions[0] and t.phrase("train") == t.instructions[0]
    for held in HELD_OUT:  # no held-out phrasing occurs inside a training one (or a demo's task)
        assert not any(held in p for p in TRAIN), held
    for p in every:  # one clause each, for the chain instruction and LISA's clause view
        assert split_clauses(p) == [p], p
    library = skill_library()
    aliases = {a for names in library.aliases() for a in names}
    assert not aliases & set(HELD_OUT)  # KISA's library knows the training phrasings only
    for p, name in TRAIN.items():
        assert parse_chain(p, library.aliases()) == [skill_index_of_task(name)]


def test_evaluation_speaks_the_held_out_phrasings():
    state, chain = C.sample_chains(1, seed=0)[0]
    told = {C.current_instruction(chain, k, "subtask") for k in range(len(chain))}
    assert told == {TASKS[t].eval_instructions[0] for t in chain}
    assert set(split_clauses(C.current_instruction(chain, 0, "chain"))) == told


def test_demos_never_begin_like_an_evaluation_chain():
    """Every evaluation chain and its prefixes of 2+ tasks, from its start state, are missing from
    the demos drawn by default; allowed, the same draws would have reproduced some of them."""
    cfg = DemoConfig(task_set="articulated", min_tasks=2, max_tasks=6, eval_num_chains=400, eval_seed=3)
    evaluation = eval_chain_list(cfg)
    assert evaluation == C.sample_chains(400, 3, 5, tasks=task_set("articulated"))
    keys = C.eval_chain_keys(evaluation)
    starts = {(s, tuple(t[:2])) for s, t in evaluation}

    def draws(allow: bool) -> list:
        rng = np.random.default_rng(0)
        return [draw_demo_chain(rng, replace(cfg, allow_eval_chains=allow)) for _ in range(300)]

    excluded = draws(False)
    assert all(overlap == 0 for *_, overlap in excluded)
    assert not {(s, tuple(t[:2])) for s, t, _ in excluded} & starts
    allowed = draws(True)
    overlapping = [(s, t, k) for s, t, k in allowed if k]
    assert overlapping, "the exclusion must have had chains to exclude"
    for s, t, k in allowed:  # the recorded overlap is the longest shared prefix
        assert k == C.eval_chain_overlap(s, t, keys)
        assert (k > 0) == ((s, tuple(t[:2])) in starts)
        if k:
            assert any(st == s and tuple(e[:k]) == tuple(t[:k]) for st, e in evaluation)
    # a whole evaluation chain inside a longer demo counts its full length
    state, chain = evaluation[0]
    assert C.eval_chain_overlap(state, [*chain, chain[0]], keys) == 5
    assert C.eval_chain_overlap(state, chain[:1], keys) == 0

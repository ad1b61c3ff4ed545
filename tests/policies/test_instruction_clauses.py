"""LISA's clause view of an instruction: a chained instruction split into clauses, each embedded by
the real MiniLM, so the skill predictor reads "which clause is current" instead of a whole chain's
token states."""

from __future__ import annotations

import pytest
import torch
from lerobot_policy_lisa import LISAConfig, LISAPolicy
from policy_toys import CHAINS, chain_accuracy, chain_batch, chain_policy, train_toy, window

from kisa_lerobot.policy_common.text import get_instruction_embedder, split_clauses
from kisa_lerobot.sim.playtable.chains import chain_instruction
from kisa_lerobot.sim.playtable.tasks import TASKS

UNSEEN_CHAINS = ((0, 2), (2, 0), (1, 3), (3, 1), (1, 0), (0, 3))
"""Pairs that never occur in ``CHAINS``."""


def test_split_clauses_recovers_the_tasks_of_a_playtable_chain():
    for name, task in TASKS.items():  # no task instruction is itself split
        for text in (*task.instructions, *task.eval_instructions):
            assert split_clauses(text) == [text.rstrip(".")], name
    chain = ["open_drawer", "turn_on_led", "move_slider_left", "lift_red_block_table", "stack_block"]
    for phrasing in ("eval", "train"):
        assert split_clauses(chain_instruction(chain, phrasing)) == [TASKS[t].phrase(phrasing) for t in chain]
    assert split_clauses("Open the drawer. Then press the button; lift it.") == [
        "Open the drawer",
        "press the button",
        "lift it",
    ]


def test_clause_embeddings_are_each_clauses_sentence_embedding():
    text = get_instruction_embedder("minilm")
    out, mask = text.clauses(["open the drawer, then turn on the led", "lift the blue block"])
    assert out.shape == (2, 2, text.dim)
    assert mask.tolist() == [[True, True], [True, False]]
    expected = text.pooled(["open the drawer", "turn on the led", "lift the blue block"])
    torch.testing.assert_close(out[0], expected[:2])
    torch.testing.assert_close(out[1, 0], expected[2])
    assert float(out[1, 1].abs().sum()) == 0.0


def test_clause_view_generalises_to_unseen_chains_better_than_tokens(tmp_path):
    """Same toy, same seeds, both views: each reaches the training chains; on chains never seen in
    training the token view is at or below chance (measured 0.05) while the clause view, whose clause
    embeddings name the same skill in every chain, is far above it (measured 0.33 at 60 steps, 0.53 at
    200; it can still learn a chain-identity shortcut, so not 1.0)."""
    unseen = {}
    for view in ("tokens", "clauses"):
        torch.manual_seed(0)
        g = torch.Generator().manual_seed(1)
        policy = chain_policy(view)
        infos = train_toy(policy, lambda g=g, p=policy: chain_batch(32, window(p), g)[0], steps=80)
        assert infos[-1]["skill_ce"] < infos[0]["skill_ce"]
        assert chain_accuracy(policy, g, CHAINS) >= 0.9, view
        unseen[view] = chain_accuracy(policy, g, UNSEEN_CHAINS)
    assert unseen["clauses"] > unseen["tokens"] + 0.2, unseen

    policy.save_pretrained(tmp_path)  # the clause view survives save / reload
    reloaded = LISAPolicy.from_pretrained(tmp_path)
    assert reloaded.config.instruction_view == "clauses"
    batch, _ = chain_batch(16, 4, g, UNSEEN_CHAINS)
    states = torch.cat([batch["observation.state"], batch["observation.environment_state"]], -1)
    valid = torch.ones(16, 4, dtype=torch.bool)
    assert torch.equal(
        reloaded.choose_skills(batch["task"], states, valid),
        policy.choose_skills(batch["task"], states, valid),
    )


def test_bad_instruction_view_or_separator_is_a_clear_error():
    with pytest.raises(ValueError, match="instruction_view='sentences'"):
        LISAConfig(instruction_view="sentences")
    with pytest.raises(ValueError, match="clause_separator"):
        LISAConfig(instruction_view="clauses", clause_separator="(unclosed")

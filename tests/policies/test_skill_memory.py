"""LISA's skill memory (``--policy.skill_memory``): the skill predictor also reads the skill its previous
decision chose. Trained on the annotated skill of the decision frame ``horizon`` frames before; at
rollout fed each row's current skill, "none" after a restart; kept by a checkpoint."""

from __future__ import annotations

from functools import partial

import pytest
import torch
from policy_toys import INSTRUCTIONS, PAPER_TRAINING, behaviour_actions, features_config, train_toy

CLAUSES = 3


def memory_policy(skill_memory: bool, horizon: int = 10):
    from lerobot_policy_lisa import LISAConfig, LISAPolicy

    cfg = LISAConfig(
        device="cpu",
        skill_source="annotations",
        num_skills=len(INSTRUCTIONS),
        context_length=4,
        horizon=horizon,
        fps=15.0,
        skill_predictor_lr=3e-3,
        instruction_view="clauses",
        skill_memory=skill_memory,
        **PAPER_TRAINING,
    )
    return LISAPolicy(features_config(cfg))


def memory_batch(b: int, w: int, horizon: int, g: torch.Generator):
    """Chains of three distinct skills; the previous decision ran clause ``k``, and state[0] says only
    whether *a* subtask just finished (+1 no, -1 yes), not which: the skill now is clause ``k`` or ``k + 1``.
    The instruction and states alone leave which clause is due open; with the previous skill it is
    decided. Returns the batch (its window of ``w`` frames, the decision at the last one), the
    previous skills [B] and the current ones [B]."""
    chains = torch.stack([torch.randperm(len(INSTRUCTIONS), generator=g)[:CLAUSES] for _ in range(b)])
    k = torch.randint(0, CLAUSES, (b,), generator=g)
    done = (torch.rand(b, generator=g) < 0.5) & (k < CLAUSES - 1)
    rows = torch.arange(b)
    previous, current = chains[rows, k], chains[rows, k + done.long()]
    skills = previous[:, None].repeat(1, w)
    skills[:, -1] = current
    state = 0.1 * torch.randn(b, w, 8, generator=g)
    state[..., 0] = torch.where(done, -1.0, 1.0)[:, None]
    batch = {
        "observation.state": state,
        "observation.environment_state": 0.1 * torch.randn(b, w, 24, generator=g),
        "action": behaviour_actions(current, w, g),
        "task": [", then ".join(INSTRUCTIONS[i] for i in c) for c in chains.tolist()],
        "skill_index": skills,
        "timestamp": torch.zeros(b),  # frame 0 mod H: the decision is the window's last frame
    }
    assert w - 1 - horizon >= 0  # the previous decision frame is inside the window
    return batch, previous, current


def accuracy(policy, g: torch.Generator, n: int = 512) -> float:
    policy.eval()
    batch, previous, current = memory_batch(n, len(policy.config.window_offsets), policy.config.horizon, g)
    t = policy.config.context_length
    states = torch.cat([batch["observation.state"], batch["observation.environment_state"]], -1)[:, -t:]
    memory = (previous,) if policy.config.skill_memory else ()
    chosen = policy.choose_skills(batch["task"], states, torch.ones(n, t, dtype=torch.bool), *memory)
    return float((chosen == current).float().mean())


def test_skill_memory_decides_which_clause_is_due():
    """Same toy, same steps: with the memory the predictor names the due clause; without it it can at
    best guess among the clauses the flag leaves open."""
    scores = {}
    for memory in (False, True):
        torch.manual_seed(0)
        g = torch.Generator().manual_seed(1)
        policy = memory_policy(memory)
        make = partial(memory_batch, 64, len(policy.config.window_offsets), policy.config.horizon, g)
        train_toy(policy, lambda make=make: make()[0], steps=150)
        scores[memory] = accuracy(policy, torch.Generator().manual_seed(2))
    assert scores[True] >= 0.85, scores
    assert scores[False] <= 0.65, scores


def test_training_reads_the_previous_decision_frame_and_none_before_the_episode():
    policy = memory_policy(True, horizon=3)
    w = len(policy.config.window_offsets)
    assert w == 4 + 2 * 3 - 1  # the window reaches one more horizon back for the previous decision
    batch, _, _ = memory_batch(3, w, 3, torch.Generator().manual_seed(0))
    batch["skill_index"][:, w - 1 - 3] = torch.tensor([2, -1, 1])  # the frame of the decision before
    pad = torch.zeros(3, w, dtype=torch.bool)
    pad[2, : w - 3] = True  # row 2's episode starts after that frame
    batch["observation.state_is_pad"] = pad
    seen = []
    forward = policy.skill_predictor.forward
    policy.skill_predictor.forward = lambda *a: seen.append(a[4]) or forward(*a)
    policy.train()
    policy(batch)
    assert seen[0].tolist() == [2, 4, 4]  # the label there; none (4) where unlabelled or padding
    policy.config.skill_memory_dropout = 1.0  # every training sample reads none ...
    policy(batch)
    assert seen[1].tolist() == [4, 4, 4]
    policy.eval()  # ... but only in training
    policy(batch)
    assert seen[2].tolist() == [2, 4, 4]


def test_rollout_feeds_each_rows_current_skill_and_none_after_a_restart(tmp_path):
    from lerobot_policy_lisa import LISAPolicy

    policy = memory_policy(True, horizon=2)
    policy.eval()
    calls = []
    choose = policy.choose_skills

    def recording(tasks, states, valid, previous):
        calls.append(previous.clone())
        return torch.tensor([1, 3])

    policy.choose_skills = recording
    obs = {"observation.state": torch.zeros(2, 8), "observation.environment_state": torch.zeros(2, 24)}
    tasks = ["open the drawer, then turn on the led"] * 2
    for step in range(5):
        if step == 4:
            tasks = [tasks[0], "lift the blue block"]  # row 1 gets a new instruction: it restarts
        policy.select_action({**obs, "task": tasks})
    none = len(INSTRUCTIONS)
    # decisions at steps 0, 2, 4; at 4 only row 0 is due by the schedule, row 1 by its restart
    assert [c.tolist() for c in calls] == [[none, none], [1, 3], [1, none]]

    policy.choose_skills = choose
    policy.save_pretrained(tmp_path)
    reloaded = LISAPolicy.from_pretrained(tmp_path)
    assert reloaded.config.skill_memory
    states, valid = torch.randn(2, 4, 32), torch.ones(2, 4, dtype=torch.bool)
    previous = torch.tensor([0, none])
    assert torch.equal(
        reloaded.choose_skills(tasks, states, valid, previous),
        policy.choose_skills(tasks, states, valid, previous),
    )
    with pytest.raises(ValueError, match="skill_memory"):
        policy.choose_skills(tasks, states, valid)


def test_skill_memory_needs_annotations():
    from lerobot_policy_lisa import LISAConfig

    with pytest.raises(ValueError, match="skill_source=annotations"):
        LISAConfig(skill_source="vq", skill_memory=True)
    with pytest.raises(ValueError, match="skill_memory_dropout"):
        LISAConfig(skill_source="annotations", skill_memory=True, skill_memory_dropout=1.5)


def test_generate_text_reads_the_rows_skill_for_its_own_goal_and_none_for_a_new_one():
    policy = memory_policy(True, horizon=2)
    policy.config.skill_texts = list(INSTRUCTIONS)
    policy.eval()
    seen = []
    choose = policy.choose_skills

    def recording(tasks, states, valid, previous):
        seen.append(int(previous[0]))
        return choose(tasks, states, valid, previous)

    policy.choose_skills = recording
    task = "open the drawer, then turn on the led"
    obs = {"observation.state": torch.zeros(1, 8), "observation.environment_state": torch.zeros(1, 24)}
    for _ in range(3):
        policy.select_action({**obs, "task": [task]})
    current = int(policy.current_skills[0])
    for goal in (task, "lift the blue block"):
        policy.generate_text({**obs, "task": [task], "query_kind": "next_subtask", "query_text": goal})
    none = len(INSTRUCTIONS)
    assert seen[-2:] == [current, none]

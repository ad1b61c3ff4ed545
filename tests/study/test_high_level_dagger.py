"""DAgger for LISA's high level: decisions recorded in real rollouts with the oracle's labels, the
skill predictor fine-tuned alone, and recipes/dagger_high_level.py beside a finished study."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch
from safetensors.torch import load_file
from study_helpers import REPO

from kisa_lerobot.sim.playtable.chain_files import load_chains
from kisa_lerobot.sim.playtable.chains import current_instruction
from kisa_lerobot.sim.playtable.tasks import TASKS, task_set
from kisa_lerobot.study.diagnostics import oracle_skills
from kisa_lerobot.study.high_level_dagger import (
    Decisions,
    fine_tune_skill_predictor,
    rollout_decisions,
    training_chains,
)
from kisa_lerobot.study.rollout import untrained_policy

ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}


def _lisa_gt(root):
    return root / "policies" / "lisa_gt" / "seed0" / "train" / "checkpoints" / "last" / "pretrained_model"


def test_training_chains_begin_like_no_evaluation_chain(study_run):
    from kisa_lerobot.sim.playtable.chains import eval_chain_keys, eval_chain_overlap

    root, _ = study_run
    held_out = load_chains(root / "eval_chains" / "chains.json")
    chains = training_chains(30, 7, task_set("articulated"), held_out)
    keys = eval_chain_keys(held_out)
    assert len(chains) == 30 and all(eval_chain_overlap(s, t, keys) == 0 for s, t in chains)
    assert chains == training_chains(30, 7, task_set("articulated"), held_out)  # deterministic


def test_subtask_mode_decisions_are_labelled_with_the_skill_their_instruction_names(study_run):
    root, _ = study_run
    chains = training_chains(1, 3, task_set("articulated"), load_chains(root / "eval_chains" / "chains.json"))
    got, avg_len = rollout_decisions(_lisa_gt(root), chains, "subtask", seed=0, num_envs=1, progress=False)
    from kisa_lerobot.study.rollout import load_pretrained

    policy = load_pretrained(_lisa_gt(root))[0]
    assert len(got) >= 2 and 0.0 <= avg_len <= 5.0
    # each instruction is one clause in the demos' phrasing and names the oracle's task
    assert all(t in TASKS[chains[0][1][0]].instructions or t in _train_phrases() for t in got.tasks)
    assert torch.equal(got.skills, oracle_skills(policy, got.tasks))
    assert got.states.shape[:2] == got.valid.shape == (len(got), policy.config.context_length)
    # a subtask's first decision reads one frame: the history restarts with each instruction
    assert int(got.valid[0].sum()) == 1
    # the skill memory (the study's default) reads none there and the row's own last choice after it
    assert policy.config.skill_memory
    firsts = got.valid.sum(-1) == 1
    assert (got.previous[firsts] == -1).all() and (got.previous[~firsts] >= 0).all()
    t, h = policy.config.context_length, policy.config.horizon
    assert all(n == t or (n - 1) % h == 0 for n in got.valid.sum(-1).tolist())  # one decision every H steps


def _train_phrases() -> set[str]:
    return {p for t in TASKS.values() for p in t.instructions}


def test_chain_mode_decisions_start_on_the_chains_first_skill(study_run):
    root, _ = study_run
    chains = training_chains(2, 5, task_set("articulated"), load_chains(root / "eval_chains" / "chains.json"))
    got, _ = rollout_decisions(_lisa_gt(root), chains, "chain", seed=0, num_envs=2, progress=False)
    from kisa_lerobot.study.rollout import load_pretrained

    names = load_pretrained(_lisa_gt(root))[0].config.skill_names
    firsts = [i for i in range(len(got)) if int(got.valid[i].sum()) == 1]  # each chain's first decision
    assert len(firsts) == 2
    assert sorted(int(got.skills[i]) for i in firsts) == sorted(
        names.index(TASKS[tasks[0]].skill) for _, tasks in chains
    )
    assert all(int(got.previous[i]) == -1 for i in firsts)
    assert set(got.tasks) == {current_instruction(tasks, 0, "chain", "train") for _, tasks in chains}


def test_fine_tuning_moves_the_skill_predictor_alone_towards_the_labels():
    policy = untrained_policy("lisa", skill_source="annotations", num_skills=4, dropout=0.0)
    g = torch.Generator().manual_seed(0)
    t, s = policy.config.context_length, policy.state_dim
    n = 64
    data = Decisions(
        ["open the drawer", "push the button"] * (n // 2),
        torch.randn(n, t, s, generator=g),
        torch.ones(n, t, dtype=torch.bool),
        torch.tensor([2, 0] * (n // 2)),
        torch.full((n,), -1),
    )
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    losses = fine_tune_skill_predictor(policy, data, steps=60, batch_size=32, lr=3e-3, seed=0, progress=False)
    assert len(losses) == 60 and sum(losses[-5:]) < 0.5 * sum(losses[:5])
    assert torch.equal(
        policy.choose_skills(data.tasks[:2], data.states[:2], data.valid[:2]), torch.tensor([2, 0])
    )
    changed = {k for k, v in policy.state_dict().items() if not torch.equal(v, before[k])}
    assert changed and all(k.startswith("skill_predictor.") for k in changed)
    assert not policy.training
    with pytest.raises(ValueError, match="outside"):
        fine_tune_skill_predictor(
            policy,
            Decisions(data.tasks[:1], data.states[:1], data.valid[:1], torch.tensor([4]), torch.tensor([-1])),
            1,
        )


def test_fine_tuning_a_skill_memory_predictor_reads_the_recorded_previous_skill():
    """Same instruction and states, the label decided by the previous skill alone: only a predictor fed
    each decision's recorded previous skill can fit it."""
    policy = untrained_policy(
        "lisa", skill_source="annotations", num_skills=4, dropout=0.0, skill_memory=True
    )
    t, s = policy.config.context_length, policy.state_dim
    n = 64
    previous = torch.tensor([-1, 0, 1] * 22)[:n]
    data = Decisions(
        ["open the drawer, then push the button"] * n,
        torch.zeros(n, t, s),
        torch.ones(n, t, dtype=torch.bool),
        previous + 1,  # none -> 0, skill 0 -> 1, skill 1 -> 2
        previous,
    )
    fine_tune_skill_predictor(policy, data, steps=80, batch_size=32, lr=3e-3, seed=0, progress=False)
    memory = torch.tensor([4, 0, 1])  # as the policy reads them: none = num_skills
    chosen = policy.choose_skills(data.tasks[:3], data.states[:3], data.valid[:3], memory)
    assert chosen.tolist() == [0, 1, 2]


def test_dagger_recipe_beside_a_finished_study(study_run):
    root, _ = study_run
    args = [
        sys.executable,
        str(REPO / "recipes" / "dagger_high_level.py"),
        "--preset=ci",
        f"--output_dir={root}",
        "--progress=false",
        "--rounds=2",
        "--chains_per_round=1",
        "--dagger_steps=3",
        "--max_demo_episodes=2",
    ]
    proc = subprocess.run(args, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-4000:]
    out = root / "high_level_dagger"
    rounds = out / "policies" / "lisa_gt" / "seed0"
    source = load_file(str(_lisa_gt(root) / "model.safetensors"))
    for r in (0, 1):
        decisions = Decisions.load(rounds / f"round{r}")
        assert len(decisions) >= 2 and len(decisions.tasks) == decisions.states.shape[0]
        weights = load_file(str(rounds / f"round{r}" / "pretrained_model" / "model.safetensors"))
        moved = {k for k in source if not torch.equal(source[k], weights[k])}
        assert moved and all(k.startswith("skill_predictor.") for k in moved)  # the low level is untouched
        for f in ("config.json", "policy_preprocessor.json", "policy_postprocessor.json"):
            assert (rounds / f"round{r}" / "pretrained_model" / f).is_file()
    for mode in ("subtask", "chain"):
        res = json.loads((out / "eval" / mode / "lisa_gt" / "seed0" / "result.json").read_text())
        assert len(res["chains"]) == len(load_chains(root / "eval_chains" / "chains.json"))
    table = (out / "results.md").read_text()
    assert table.count("| lisa_gt:before | 1 |") == 2 and table.count("| lisa_gt:dagger | 1 |") == 2
    rows = (out / "results.csv").read_text().splitlines()[1:]
    assert sorted(r.split(",")[1] for r in rows) == [
        "lisa_gt:before",
        "lisa_gt:before",
        "lisa_gt:dagger",
        "lisa_gt:dagger",
    ]
    assert (out / "results.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = subprocess.run(args, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0 and "[skip] high_level_dagger/round1" in again.stdout  # resumable

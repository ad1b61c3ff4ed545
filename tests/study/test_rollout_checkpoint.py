"""Rollouts of checkpoints that ``lerobot-train`` produced (in the recipe run), through LeRobot's
own loading path, in both instruction modes."""

from __future__ import annotations

import json

import pytest

from kisa_lerobot.sim.playtable.chain_files import load_chains
from kisa_lerobot.study.rollout import (
    CheckpointNotFoundError,
    load_pretrained,
    resolve_pretrained_dir,
    rollout_checkpoint,
)


def test_rollout_reproduces_the_recipe_evaluation(study_run):
    """Same checkpoint, chains and env seed, but a different vector env (1 in-process env instead of
    2 worker processes): the per-chain outcomes must be identical."""
    root, _ = study_run
    recorded = json.loads((root / "eval/chain/lisa_kisa/seed0/result.json").read_text())
    chains = load_chains(root / "eval_chains/chains.json")
    res = rollout_checkpoint(
        root / "policies/lisa_kisa/seed0/train",
        num_chains=0,
        chains=chains,
        seed=1000,
        instruction_mode="chain",
        num_envs=1,
        use_async=False,
        progress=False,
    )
    assert [(c.tasks, c.subtasks_done, c.steps) for c in res.chains] == [
        (c["tasks"], c["subtasks_done"], c["steps"]) for c in recorded["chains"]
    ]
    assert res.success_at == recorded["success_at"] and res.avg_len == recorded["avg_len"]


def test_rollout_subtask_mode_json(study_run, tmp_path):
    root, _ = study_run
    out = tmp_path / "lcbc.json"
    res = rollout_checkpoint(
        root / "policies/lcbc/seed0/train/checkpoints/last/pretrained_model",
        num_chains=2,
        seed=3,
        instruction_mode="subtask",
        num_envs=2,
        use_async=False,
        output=out,
        progress=False,
    )
    doc = json.loads(out.read_text())
    assert doc["instruction_mode"] == "subtask" and doc["num_chains"] == 2
    assert len(doc["success_at"]) == 5 and 0.0 <= doc["avg_len"] <= 5.0
    assert set(doc["task_success_rate"]) <= set(doc["task_attempts"])
    # a chain that fails its first subtask uses exactly the per-subtask budget
    for c in res.chains:
        assert c.steps >= 1 and (c.subtasks_done > 0 or c.steps == res.subtask_steps)


def test_loading_uses_saved_processors_and_rejects_non_checkpoints(study_run, tmp_path):
    root, _ = study_run
    policy, pre, post = load_pretrained(root / "policies/lisa_gt/seed0/train")
    assert policy.name == "lisa" and policy.config.skill_source == "annotations"
    assert policy.config.num_skills is not None and not policy.training
    names = [type(s).__name__ for s in pre.steps]
    assert "SkillAnnotationLookupStep" in names and any("Normalizer" in n for n in names)
    with pytest.raises(CheckpointNotFoundError, match="pretrained_model"):
        resolve_pretrained_dir(tmp_path)
    with pytest.raises(ValueError, match="instruction_mode"):
        rollout_checkpoint(root / "policies/lcbc/seed0/train", num_chains=1, instruction_mode="bogus")

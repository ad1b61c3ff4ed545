"""The first-skill probe on checkpoints the recipe trained with lerobot-train (the ci preset run)."""

from __future__ import annotations

import json

import pytest
import torch

from kisa_lerobot.sim.playtable.chains import chain_instruction, sample_chains
from kisa_lerobot.sim.playtable.tasks import get_task, task_set
from kisa_lerobot.study.rollout import load_pretrained
from kisa_lerobot.study.skill_probe import SkillProbeConfig, first_skill_accuracy, probe


def test_probe_counts_the_high_levels_first_choice(study_run, tmp_path):
    root, _ = study_run
    ckpt = root / "policies/lisa_gt/seed0/train"
    out = probe(SkillProbeConfig(checkpoint=str(ckpt), num_chains=6, seed=5, output=str(tmp_path / "p.json")))
    assert json.loads((tmp_path / "p.json").read_text()) == out
    assert out["num_chains"] == 6 and sum(n for _, n in out["per_task"].values()) == 6
    chains = sample_chains(6, 5, 5, tasks=task_set("articulated"))
    assert sorted(out["per_task"]) == sorted({t[0] for _, t in chains})
    assert out["accuracy"] == sum(h for h, _ in out["per_task"].values()) / 6

    # the same count by hand: the skill predictor at the start state, whose history window holds one
    # valid frame at its last position (earlier ones padded, as before an episode's start in training)
    from lerobot.envs.utils import preprocess_observation

    from kisa_lerobot.policy_common.features import gather_states
    from kisa_lerobot.sim.playtable.evaluation import make_vec_env

    policy, pre, _ = load_pretrained(ckpt)
    vec = make_vec_env(1, False, {"render": False}, 5, instruction_mode="chain")
    hits = 0
    for i, (state, tasks) in enumerate(chains):
        vec.set_attr("pending_chain", [(state, list(tasks), 5 + i)])
        obs, _ = vec.reset()
        item = pre({**preprocess_observation(obs), "task": [chain_instruction(tasks)]})
        frame, _ = gather_states(item, policy.config)
        t = policy.config.context_length
        window = torch.zeros(1, t, frame.shape[-1])
        window[:, -1] = frame
        valid = torch.zeros(1, t, dtype=torch.bool)
        valid[:, -1] = True
        first = torch.tensor([policy.config.num_skills])  # a chain's first decision remembers none
        memory = (first,) if policy.config.skill_memory else ()
        chosen = int(policy.choose_skills(item["task"], window, valid, *memory)[0])
        hits += policy.config.skill_names[chosen] == get_task(tasks[0]).skill
    vec.close()
    assert out["accuracy"] == hits / 6


def test_probe_refuses_a_vq_checkpoint(study_run):
    root, _ = study_run
    with pytest.raises(ValueError, match="skill_source=annotations"):
        first_skill_accuracy(root / "policies/lisa/seed0/train", num_chains=2, progress=False)

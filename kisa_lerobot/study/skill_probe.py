"""How often a LISA checkpoint's high level picks the right first skill of unseen Playtable chains.

Why: a rollout's average length mixes the two levels' errors (a right skill badly executed and a wrong
skill both end the chain). At a chain's start state the current skill is known, the first task's, so
the skill predictor's first choice there measures the high level alone — e.g. whether it reads the
first clause of "open the drawer, then turn on the led, ..." — with no rollout (env resets only).
Only for ``--policy.skill_source=annotations`` checkpoints, whose skills have names.

    python -m kisa_lerobot.commands.skill_probe --checkpoint=<run>/checkpoints/last/pretrained_model
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from kisa_lerobot.cli import ConfigError
from kisa_lerobot.study.rollout import CheckpointChainPolicy, make_rollout_env


@dataclass
class SkillProbeConfig:
    checkpoint: str = ""
    """A lerobot-train output dir or its pretrained_model folder (LISA, skill_source=annotations)."""
    num_chains: int = 100
    seed: int = 777
    """Chain sampler seed; the env seed of chain i is seed + i."""
    task_set: str = "articulated"
    chain_length: int = 5
    device: str = "cpu"
    output: str | None = None
    """Write the result as JSON here."""


def first_skill_accuracy(
    checkpoint: str | Path,
    num_chains: int = 100,
    seed: int = 777,
    task_set: str = "articulated",
    chain_length: int = 5,
    device: str = "cpu",
    progress: bool = True,
) -> dict:
    """{"accuracy", "num_chains", "per_task": {first task: [hits, chains]}} for the checkpoint's first
    skill choice at the start state of ``num_chains`` sampled chains."""
    from kisa_lerobot.sim.playtable.chains import chain_instruction, sample_chains
    from kisa_lerobot.sim.playtable.tasks import get_task
    from kisa_lerobot.sim.playtable.tasks import task_set as tasks_of_set

    if num_chains < 1:
        raise ValueError(f"num_chains must be >= 1, got {num_chains}.")
    policy = CheckpointChainPolicy(checkpoint, device)
    inner = policy.policy
    names = getattr(inner.config, "skill_names", None)
    if policy.policy_type != "lisa" or inner.config.skill_source != "annotations" or not names:
        raise ValueError(
            f"{checkpoint} is not a LISA checkpoint trained with --policy.skill_source=annotations (it has no "
            "named skills to compare with the chain's first task); probe a lisa_kisa / lisa_gt / lisa_weak run."
        )
    chains = sample_chains(num_chains, seed, chain_length, tasks=tasks_of_set(task_set))
    vec = make_rollout_env(1, chain_length, "chain", use_async=False)
    hits: Counter[str] = Counter()
    seen: Counter[str] = Counter()
    try:
        for i, (state, tasks) in enumerate(tqdm(chains, desc="first-skill probe", disable=not progress)):
            vec.set_attr("pending_chain", [(state, list(tasks), seed + i)])
            obs, _ = vec.reset()
            policy.reset([0])
            policy.act(obs, [chain_instruction(tasks)])
            chosen = int(inner.current_skills[0])
            seen[tasks[0]] += 1
            hits[tasks[0]] += int(names[chosen] == get_task(tasks[0]).skill)
    finally:
        vec.close()
    return {
        "accuracy": sum(hits.values()) / len(chains),
        "num_chains": len(chains),
        "per_task": {t: [hits[t], seen[t]] for t in sorted(seen)},
    }


def probe(cfg: SkillProbeConfig) -> dict:
    """``first_skill_accuracy`` with ``cfg``'s settings, written to ``cfg.output`` when given."""
    if not cfg.checkpoint:
        raise ConfigError("--checkpoint is required (a LISA lerobot-train run trained on annotations).")
    result = first_skill_accuracy(
        cfg.checkpoint, cfg.num_chains, cfg.seed, cfg.task_set, cfg.chain_length, cfg.device
    )
    if cfg.output:
        Path(cfg.output).write_text(json.dumps(result, indent=2), encoding="utf-8")
    return result

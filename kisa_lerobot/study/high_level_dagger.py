"""LISA's high level trained on the states its own rollouts reach (DAgger for the skill predictor).

Why: teacher forced on the demos, LISA's skill predictor picks the annotated skill nearly always; in
its own closed loop it can run a wrong skill in most failed subtasks (``diagnostics.closed_loop_skill_choice``
measures it): the states the policy reaches (a drawer left half open, the arm where no demo had it) and
CALVIN's subtask-mode context are not the demos'. DAgger (Ross et al., 2011) for the high level: roll the policy
out on training chains (the demos' phrasings; no chain the evaluation holds out), label every decision
the high level took with the oracle's choice there, the skill of the subtask the chain is on, and
fine-tune the skill predictor on the demos' decisions and every rollout's so far; repeat with the
fine-tuned policy. The low level is left as it is: LISA's two levels are trained decoupled (no gradient
crosses between them), so the skill predictor can be trained alone.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from tqdm.auto import tqdm

from kisa_lerobot.sim.playtable.tasks import TASKS
from kisa_lerobot.study.diagnostics import AdapterTap, _ChainTap, demo_decisions, tapped_rollout
from kisa_lerobot.study.stages import Stage, run_stage


@dataclass
class Decisions:
    """What the skill predictor read at N decisions and the oracle's skill there."""

    tasks: list[str]
    states: torch.Tensor  # [N, T, S], normalised as the policy reads them
    valid: torch.Tensor  # [N, T] bool
    skills: torch.Tensor  # [N] int64, indices in the checkpoint's library
    previous: torch.Tensor  # [N] int64: the skill the previous decision chose (-1 none), for skill_memory

    def __len__(self) -> int:
        return len(self.tasks)

    @classmethod
    def cat(cls, parts: Sequence[Decisions]) -> Decisions:
        parts = [p for p in parts if len(p)]
        if not parts:
            raise ValueError("No decisions to join: every part is empty.")
        return cls(
            [t for p in parts for t in p.tasks],
            torch.cat([p.states for p in parts]),
            torch.cat([p.valid for p in parts]),
            torch.cat([p.skills for p in parts]),
            torch.cat([p.previous for p in parts]),
        )

    def save(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        save_file(
            {
                "states": self.states.contiguous(),
                "valid": self.valid.contiguous(),
                "skills": self.skills,
                "previous": self.previous,
            },
            str(directory / "decisions.safetensors"),
        )
        (directory / "decisions_tasks.json").write_text(json.dumps(self.tasks), encoding="utf-8")

    @classmethod
    def load(cls, directory: Path) -> Decisions:
        t = load_file(str(directory / "decisions.safetensors"))
        tasks = json.loads((directory / "decisions_tasks.json").read_text(encoding="utf-8"))
        return cls(tasks, t["states"], t["valid"], t["skills"], t["previous"])

    def memory(self, idx: torch.Tensor, num_skills: int) -> torch.Tensor:
        """The previous skills of rows ``idx`` as a skill_memory predictor reads them (none = ``num_skills``)."""
        prev = self.previous[idx]
        return torch.where(prev < 0, num_skills, prev)


class _DecisionRecorder(AdapterTap):
    """A chain policy adapter that records every decision LISA's high level takes on a live row (its
    instruction, state window and validity, as ``choose_skills`` gets them) with the oracle's skill:
    that of the subtask the row's chain is on (``_ChainTap``)."""

    def __init__(self, adapter, env: _ChainTap):
        super().__init__(adapter, env)
        policy = adapter.policy
        self.names = list(policy.config.skill_names)
        self._choose = policy.choose_skills
        policy.choose_skills = self._record
        self._oracle: list[int] = []
        self.parts: list[Decisions] = []

    def act(self, obs, instructions):
        env = self.env
        self._oracle = [
            self.names.index(TASKS[env.tasks[i][env.k[i]]].skill)
            if text and env.tasks[i] is not None and env.k[i] < len(env.tasks[i])
            else -1
            for i, text in enumerate(instructions)
        ]
        return self.adapter.act(obs, instructions)

    def _record(
        self,
        tasks: list[str],
        states: torch.Tensor,
        valid: torch.Tensor,
        previous: torch.Tensor | None = None,
    ) -> torch.Tensor:
        policy = self.adapter.policy
        # a row decides when its step count since its restart is a multiple of H (as in _chunk)
        due = torch.remainder(policy.history.steps.cpu(), policy.config.horizon) == 0
        oracle = torch.tensor(self._oracle, dtype=torch.long)
        rows = (due & (oracle >= 0)).nonzero().reshape(-1)
        if len(rows):
            self.parts.append(
                Decisions(
                    [tasks[i] for i in rows.tolist()],
                    states.cpu()[rows].clone(),
                    valid.cpu()[rows].clone(),
                    oracle[rows],
                    _as_decision_previous(previous, len(tasks), policy.config.num_skills)[rows],
                )
            )
        return self._choose(tasks, states, valid, previous)


def _as_decision_previous(previous: torch.Tensor | None, n: int, num_skills: int) -> torch.Tensor:
    """A policy's skill memory [n] (none = ``num_skills``; None without skill_memory) as Decisions keep it."""
    if previous is None:
        return torch.full((n,), -1, dtype=torch.long)
    previous = previous.cpu().long()
    return torch.where(previous >= num_skills, -1, previous)


def rollout_decisions(
    checkpoint: str | Path,
    chains: Sequence,
    instruction_mode: str,
    seed: int = 0,
    num_envs: int = 2,
    progress: bool = True,
) -> tuple[Decisions, float]:
    """The decisions a LISA checkpoint (trained on annotations) takes running ``chains`` under CALVIN's
    protocol, instructed in the demos' phrasings, each labelled with the oracle's skill; and the run's
    average length."""
    res, _, recorder = tapped_rollout(
        checkpoint, chains, instruction_mode, "train", seed, num_envs, progress, _DecisionRecorder
    )
    # joined out of inference mode, so the fine-tuning can backpropagate through ops on them
    return Decisions.cat(recorder.parts), float(res.avg_len)


def demo_training_decisions(
    policy, preprocessor, dataset_root: str | Path, episodes_file: str | Path, max_episodes: int = 200
) -> Decisions:
    """The demos' own decisions in both instruction modes, in their own phrasings (what the skill
    predictor was trained on), so fine-tuning on rollouts does not forget them."""
    n = policy.config.num_skills
    parts = [
        Decisions(list(tasks), windows, valid, skills, _as_decision_previous(previous, len(tasks), n))
        for _, _, tasks, windows, valid, skills, previous in demo_decisions(
            policy, preprocessor, dataset_root, episodes_file, max_episodes, phrasings=("train",)
        )
    ]
    return Decisions.cat(parts)


def fine_tune_skill_predictor(
    policy,
    data: Decisions,
    steps: int,
    batch_size: int = 256,
    lr: float | None = None,
    seed: int = 0,
    progress: bool = True,
) -> list[float]:
    """Cross-entropy on the oracle's skills for ``policy.skill_predictor`` alone (Adam at ``lr``,
    default the policy's ``skill_predictor_lr``), batches drawn uniformly from ``data``; the rest of
    the policy is not touched. Returns the loss of every step; the policy is left in eval mode."""
    if steps < 1 or len(data) == 0:
        raise ValueError(
            f"Fine-tuning needs steps >= 1 and decisions, got {steps} steps, {len(data)} decisions."
        )
    if int(data.skills.min()) < 0 or int(data.skills.max()) >= policy.config.num_skills:
        raise ValueError(
            f"Decision labels span [{int(data.skills.min())}, {int(data.skills.max())}], outside the "
            f"checkpoint's {policy.config.num_skills} skills."
        )
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    cfg = policy.config
    device = next(policy.parameters()).device
    states, valid, skills = data.states.clone(), data.valid.clone(), data.skills.clone()
    optim = torch.optim.Adam(policy.skill_predictor.parameters(), lr=lr or policy.config.skill_predictor_lr)
    losses = []
    policy.train()
    try:
        for _ in tqdm(range(steps), desc="high level", disable=not progress):
            idx = torch.randint(len(data), (min(batch_size, len(data)),), generator=gen)
            memory = data.memory(idx, cfg.num_skills).to(device) if cfg.skill_memory else None
            logits = policy.skill_logits(
                [data.tasks[i] for i in idx.tolist()], states[idx].to(device), valid[idx].to(device), memory
            )
            loss = F.cross_entropy(logits, skills[idx].to(device))
            optim.zero_grad(set_to_none=True)
            loss.backward()
            optim.step()
            losses.append(float(loss.detach()))
    finally:
        policy.eval()
    return losses


def save_policy_like(policy, source: Path, target: Path) -> Path:
    """Write ``policy`` as a LeRobot ``pretrained_model`` folder at ``target`` (safetensors + JSON
    config), with the processors of the checkpoint at ``source``; atomically (a temporary folder renamed)."""
    tmp = target.with_name(target.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(source, tmp)
    policy.save_pretrained(tmp)
    shutil.rmtree(target, ignore_errors=True)
    tmp.rename(target)
    return target


def training_chains(n: int, seed: int, tasks, eval_chains: Sequence) -> list:
    """``n`` 5-task chains for the rollouts, none beginning like an evaluation chain from the same
    start state (the demos' own rule, ``eval_chain_overlap``)."""
    from kisa_lerobot.sim.playtable.chains import eval_chain_keys, eval_chain_overlap, sample_chains

    keys = eval_chain_keys(eval_chains)
    out, draw = [], 0
    while len(out) < n:
        batch = sample_chains(2 * n, seed + 7919 * draw, 5, tasks=tasks)
        out += [c for c in batch if eval_chain_overlap(c[0], c[1], keys) == 0]
        draw += 1
    return out[:n]


@dataclass
class DaggerSettings:
    rounds: int = 2
    chains_per_round: int = 40
    """Training chains rolled out per round and instruction mode (new chains every round)."""
    modes: tuple[str, ...] = ("subtask", "chain")
    steps: int = 1500
    """Fine-tuning steps of the skill predictor per round."""
    batch_size: int = 256
    lr: float | None = None
    """Adam's learning rate (None: the checkpoint's skill_predictor_lr)."""
    max_demo_episodes: int = 200
    num_envs: int = 8
    seed: int = 0
    progress: bool = True


def _round(
    policy, source: Path, current: Path, chains: Sequence, seen: Decisions, d: Path, s: DaggerSettings, r: int
) -> dict:
    """One DAgger round: ``current`` rolls out ``chains`` in each mode, the decisions are saved, the
    skill predictor of ``policy`` is fine-tuned on them and ``seen``, and saved at ``d/pretrained_model``."""
    parts, lengths = [], {}
    for i, mode in enumerate(s.modes):
        got, lengths[mode] = rollout_decisions(
            current, chains, mode, s.seed + 100_000 * r + 10_000 * i, s.num_envs, s.progress
        )
        parts.append(got)
    Decisions.cat(parts).save(d)
    losses = fine_tune_skill_predictor(
        policy, Decisions.cat([seen, *parts]), s.steps, s.batch_size, s.lr, s.seed + r, s.progress
    )
    save_policy_like(policy, source, d / "pretrained_model")
    return {
        "rollout_avg_len": lengths,
        "decisions": sum(len(p) for p in parts),
        "final_loss": float(np.mean(losses[-50:])),
    }


def dagger_high_level(
    checkpoint: str | Path,
    output_dir: str | Path,
    dataset_root: str | Path,
    episodes_file: str | Path,
    chains: Sequence,
    settings: DaggerSettings,
) -> Path:
    """``settings.rounds`` DAgger rounds for a LISA checkpoint's high level; each round is a resumable
    stage under ``output_dir/round<r>`` (its rollouts' decisions and its checkpoint). ``chains``: at
    least ``rounds * chains_per_round`` training chains. Returns the last round's ``pretrained_model``."""
    from kisa_lerobot.study.rollout import load_pretrained, resolve_pretrained_dir

    s = settings
    source = resolve_pretrained_dir(checkpoint)
    out = Path(output_dir)
    need = s.rounds * s.chains_per_round
    if len(chains) < need:
        raise ValueError(
            f"{s.rounds} rounds of {s.chains_per_round} chains need {need} chains, got {len(chains)}."
        )
    stages, parts = [], []
    for r in range(s.rounds):
        these = list(chains[r * s.chains_per_round : (r + 1) * s.chains_per_round])
        conf = {
            "checkpoint": str(source),
            "round": r,
            "chains": [[repr(c[0]), list(c[1])] for c in these],
            **{k: v for k, v in vars(s).items() if k != "progress"},
        }
        stages.append(Stage(f"high_level_dagger/round{r}", out / f"round{r}", conf))
        parts.append(these)
    todo = [r for r, stage in enumerate(stages) if not stage.is_done()]
    for stage in stages[: todo[0] if todo else None]:
        print(f"[skip] {stage.name}: done ({stage.directory})")
    if todo:
        first = todo[0]  # rounds before it are done: resume from the weights the last one saved
        current = source if first == 0 else stages[first - 1].directory / "pretrained_model"
        policy, pre, _ = load_pretrained(current)
        seen = [demo_training_decisions(policy, pre, dataset_root, episodes_file, s.max_demo_episodes)]
        seen += [Decisions.load(stage.directory) for stage in stages[:first]]
        for r in range(first, s.rounds):
            stage = stages[r]
            run_stage(
                stage,
                partial(
                    _round, policy, source, current, parts[r], Decisions.cat(seen), stage.directory, s, r
                ),
            )
            seen.append(Decisions.load(stage.directory))
            current = stage.directory / "pretrained_model"
    return stages[-1].directory / "pretrained_model"

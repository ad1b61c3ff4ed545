"""A/B of the policies' levers (issue 31): action chunks, the gripper head, state noise, the training
budget, beside a finished study on the same data.

    bash .ci/uv run python recipes/ab_policy_levers.py --preset standard
    bash .ci/uv run python recipes/ab_policy_levers.py --preset standard --arms='[default,chunk10_ensemble]'

Each arm is the study's LCBC and LISA+GT (``--ab_methods``) with lerobot-train flags added, or a
training budget scaled (``steps``: a cheaper step buys more in the same wall time); ``default`` is
the study's own runs. Arms are relative to the preset's settings: the docs/results.md A/Bs of
2026-12-23/24 ran on the earlier standard preset (``--policy_d_model=128 --policy_batch_size=64
--policy_steps=2000``). The study's stages run in the same ``output_dir`` (demos, chains, policy data:
a finished ``train_lisa_kisa.py`` run with the same flags is reused), every arm is trained once per
policy seed and evaluated on the study's chains in its instruction modes. Writes
``<output_dir>/ab_policy_levers/results.{md,csv,png}`` with each arm's training wall time.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering
os.environ.setdefault("HF_HUB_OFFLINE", "1")  # everything is local; never wait on the hub

from dataclasses import dataclass, field  # noqa: E402

from kisa_lerobot.cli import ConfigError, command  # noqa: E402
from kisa_lerobot.study.ab import Arm  # noqa: E402
from kisa_lerobot.study.config import StudyConfig  # noqa: E402
from kisa_lerobot.study.policy_training import ANNOTATED_METHODS  # noqa: E402

ARMS: dict[str, Arm] = {
    "default": Arm(),
    # ACT's chunks and temporal ensembling (its default coefficient)
    "chunk10_ensemble": Arm(("--policy.chunk_size=10", "--policy.temporal_ensemble_coeff=0.01")),
    # chunks executed open loop, half a chunk at a time
    "chunk10_queue5": Arm(("--policy.chunk_size=10", "--policy.n_action_steps=5")),
    "binary_gripper": Arm(("--policy.binary_gripper=true",)),
    "state_noise": Arm(("--policy.state_noise_std=0.1",)),
    # LISA's skill predictor also trained on CALVIN's subtask-mode view (one clause, context cut at the
    # subtask's start) for 30 % of the samples (the default since issue 31), or on the chain instruction only
    "subtask_clauses": Arm(("--policy.subtask_instruction_prob=0.3",), only=("lisa_gt",)),
    "chain_instruction_only": Arm(("--policy.subtask_instruction_prob=0.0",), only=("lisa_gt",)),
    # the skill predictor also reads its previous decision's skill (LISA on annotations)
    "skill_memory": Arm(
        ("--policy.skill_memory=true",),
        only=ANNOTATED_METHODS,
    ),
    # ... and reads "none" instead for 30 % of its training samples (it must also find the clause alone)
    "skill_memory_dropout": Arm(
        ("--policy.skill_memory=true", "--policy.skill_memory_dropout=0.3"),
        only=ANNOTATED_METHODS,
    ),
    "skill_memory_steps_x2": Arm(
        ("--policy.skill_memory=true",),
        steps=2.0,
        only=ANNOTATED_METHODS,
    ),
    # noise on the instruction embeddings the skill predictor reads (training only): an unseen phrasing
    # settled from the state rather than from its nearest training phrasing
    "instruction_noise": Arm(("--policy.instruction_noise_std=0.025",), only=ANNOTATED_METHODS),
    # the frames that finish a subtask (the last 8 of each annotated segment) weigh 4x in the bc loss
    "completion_x4": Arm(("--policy.completion_weight=3",), only=ANNOTATED_METHODS),
    # LeRobot's EMA of the weights (Diffusion Policy's warmup schedule), the averaged weights evaluated
    "ema_warmup": Arm(("--ema.type=warmup",)),
    # the Adam lr of the low level and LCBC (LISA's skill predictor keeps its own): the presets' 6e-3,
    # the 3e-3 they had before, a third of that, and twice the presets'
    "lr1e-3": Arm(("--policy.optimizer_lr=0.001",)),
    "lr3e-3": Arm(("--policy.optimizer_lr=0.003",)),
    "lr6e-3": Arm(("--policy.optimizer_lr=0.006",)),
    "lr1.2e-2": Arm(("--policy.optimizer_lr=0.012",)),
    # the training budget itself: points of a learning curve over steps
    "steps_x2": Arm(steps=2.0),
    "steps_x3": Arm(steps=3.0),
    "steps_x5": Arm(steps=5.0),
    # half the width: a step about half the cost, so twice the steps in about the same time
    "width64_steps_x2": Arm(("--policy.d_model=64",), steps=2.0),
    # a quarter of the FLOPs per sample (the step is matmul-bound): twice the batch at 5x the steps,
    # about the wall time of steps_x5 at the full width
    "width64_batch128_steps_x5": Arm(("--policy.d_model=64", "--batch_size=128"), steps=5.0),
}


@dataclass
class ABConfig(StudyConfig):
    arms: list[str] = field(default_factory=lambda: list(ARMS))
    """The arms to train (names of ``ARMS``), in the table's order."""
    ab_methods: list[str] = field(default_factory=lambda: ["lcbc", "lisa_gt"])
    """The study's methods every arm trains."""


def run_ab(cfg: ABConfig) -> dict:
    from dataclasses import replace
    from pathlib import Path

    from kisa_lerobot.study import pipeline as study
    from kisa_lerobot.study.ab import arm_runs, write_arm_results
    from kisa_lerobot.study.config import resolve
    from kisa_lerobot.study.policy_data import stage_policy_data

    unknown = [a for a in cfg.arms if a not in ARMS]
    if unknown or not cfg.arms:
        raise ConfigError(f"--arms must be a non-empty list of {list(ARMS)}, got {cfg.arms}.")
    if any(m.startswith("lisa_") and m not in ("lisa_gt",) for m in cfg.ab_methods):
        raise ConfigError("--ab_methods reads the oracle's labels only: choose from lcbc, lisa, lisa_gt.")
    r = resolve(replace(cfg, methods=list(cfg.ab_methods)))  # the policy data these train on, no KISA
    root = Path(r.output_dir)
    root.mkdir(parents=True, exist_ok=True)
    demos = study.stage_demos(r, root)
    chains = study.stage_chains(r, root)
    data = stage_policy_data(r, root, demos, None, study.Encoders(r))
    results = arm_runs(r, root, data, chains, r.methods, {a: ARMS[a] for a in cfg.arms}, "ab_policy_levers")
    notes = [
        f"preset `{r.preset}`: {r.policy_episodes} policy demos, {r.policy_steps} lerobot-train steps x "
        f"batch {r.policy_batch_size} (an arm's `steps` scales them), {r.eval_chains} chains of 5, env seed "
        f"{r.eval_seed}; mean ± sample std over {r.policy_seeds} policy seed(s).",
        *(
            f"`{a}`: {' '.join(ARMS[a].flags) or 'the study settings'}"
            + (f", {ARMS[a].steps:g}x the steps" if ARMS[a].steps != 1.0 else "")
            for a in cfg.arms
        ),
    ]
    return write_arm_results(
        results, root / "ab_policy_levers", "Policy levers A/B (issue 31)", notes, study.MODE_TITLES
    )


@command("ab_policy_levers.py")
def main(cfg: ABConfig) -> None:
    print(f"results: {run_ab(cfg)['md']}")


if __name__ == "__main__":
    main()

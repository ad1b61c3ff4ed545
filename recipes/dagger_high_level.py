"""DAgger for LISA's high level beside a finished study (issue 31): its skill predictor fine-tuned on
the decisions its own rollouts take, labelled with the oracle's skill, then evaluated as the study's.

    bash .ci/uv run python recipes/dagger_high_level.py --preset standard
    bash .ci/uv run python recipes/dagger_high_level.py --preset standard --arm=subtask_clauses --rounds=3

Reads the study at ``--output_dir`` (``train_lisa_kisa.py`` with the same flags finished; with
``--arm``, that arm of ``ab_policy_levers.py`` too). Rollouts run training chains in the demos'
phrasings, none beginning like an evaluation chain; the evaluation is the study's (its chains, the
held-out phrasings, both instruction modes). Writes ``high_level_dagger/`` in the study's (or the
arm's) folder: per method and seed the rounds' decisions and checkpoints, ``eval/<mode>/...``, and
``results.{md,csv,png}`` (success at 1..5 and average length before and after, per mode).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from dataclasses import dataclass, field  # noqa: E402

from kisa_lerobot.cli import ConfigError, command  # noqa: E402
from kisa_lerobot.study.config import StudyConfig  # noqa: E402


@dataclass
class DaggerConfig(StudyConfig):
    dagger_methods: list[str] = field(default_factory=lambda: ["lisa_gt"])
    """LISA methods trained on annotations whose high level is fine-tuned (their labels name tasks)."""
    arm: str = ""
    """Start from this ``ab_policy_levers.py`` arm's runs (``<output_dir>/ab_policy_levers/<arm>/``)."""
    rounds: int = 3
    """DAgger rounds: roll out, label, fine-tune; each round rolls out the previous round's policy."""
    chains_per_round: int = 40
    """Training chains rolled out per round and instruction mode."""
    dagger_steps: int = 1500
    """Skill-predictor fine-tuning steps per round, on the demos' decisions and every round's so far."""
    dagger_batch_size: int = 256
    dagger_lr: float | None = None
    """Adam's learning rate for the fine-tuning (None: the checkpoint's skill_predictor_lr)."""
    max_demo_episodes: int = 200
    """Policy demos whose decisions join the fine-tuning data."""


def run(cfg: DaggerConfig) -> dict:
    from pathlib import Path

    from kisa_lerobot.sim.playtable.chain_files import load_chains
    from kisa_lerobot.sim.playtable.tasks import task_set
    from kisa_lerobot.study.config import resolve
    from kisa_lerobot.study.high_level_dagger import DaggerSettings, dagger_high_level, training_chains
    from kisa_lerobot.study.pipeline import MODE_TITLES, stage_eval
    from kisa_lerobot.study.results import bar_plot, markdown_table, summarise_methods, write_csv

    r = resolve(cfg)
    root = Path(r.output_dir)
    runs = root / "ab_policy_levers" / cfg.arm if cfg.arm else root
    if not (runs / "policies").is_dir():
        raise ConfigError(
            f"No trained policies under {runs}: run train_lisa_kisa.py (or ab_policy_levers.py "
            f"--arms='[{cfg.arm}]') with the same flags first."
        )
    out = runs / "high_level_dagger"
    eval_chains_path = root / "eval_chains" / "chains.json"
    eval_chains = load_chains(eval_chains_path)
    chains = training_chains(
        cfg.rounds * cfg.chains_per_round, r.eval_seed + 500_000, task_set(r.task_set), eval_chains
    )
    settings = DaggerSettings(
        rounds=cfg.rounds,
        chains_per_round=cfg.chains_per_round,
        modes=tuple(r.instruction_modes),
        steps=cfg.dagger_steps,
        batch_size=cfg.dagger_batch_size,
        lr=cfg.dagger_lr,
        max_demo_episodes=cfg.max_demo_episodes,
        num_envs=r.eval_envs,
        progress=r.progress,
    )
    demos = root / "demos" / "policy" / "data" / "train" / "meta" / "playtable_episodes.json"
    gt = root / "policy_data" / "ground_truth" / "data"
    ckpts: dict[str, dict[int, Path]] = {}
    for m in cfg.dagger_methods:
        for seed in range(r.policy_seeds):
            settings.seed = r.eval_seed + 1000 * seed
            ckpts.setdefault(m, {})[seed] = dagger_high_level(
                runs / "policies" / m / f"seed{seed}" / "train",
                out / "policies" / m / f"seed{seed}",
                gt,
                demos,
                chains,
                settings,
            )
    files = stage_eval(r, out, eval_chains_path, ckpts)
    groups, tables = {}, []
    for mode, per_method in files.items():
        before = {
            f"{m}:before": {s: runs / "eval" / mode / m / f"seed{s}" / "result.json" for s in per_seed}
            for m, per_seed in per_method.items()
        }
        after = {f"{m}:dagger": per_seed for m, per_seed in per_method.items()}
        groups[mode] = summarise_methods({**before, **after}, {})
        tables.append(markdown_table(groups[mode], f"{MODE_TITLES[mode]}: before / after DAgger"))
    notes = [
        f"- {cfg.rounds} rounds x {cfg.chains_per_round} training chains per mode (the demos' phrasings), "
        f"{cfg.dagger_steps} steps x {cfg.dagger_batch_size} per round; the study's {len(eval_chains)} "
        f"evaluation chains in held-out phrasings, mean ± std over {r.policy_seeds} seeds.",
    ]
    text = (
        "## LISA's high level fine-tuned on its own rollouts (DAgger)\n\n"
        + "\n".join(tables)
        + "\n"
        + "\n".join(notes)
    )
    (out / "results.md").write_text(text + "\n", encoding="utf-8")
    write_csv(groups, out / "results.csv")
    bar_plot(groups, out / "results.png", "LISA's high level before / after DAgger: mean ± std over seeds")
    print(text)
    return {"md": out / "results.md", "png": out / "results.png", "eval": files}


@command("dagger_high_level.py")
def main(cfg: DaggerConfig) -> None:
    print(f"DAgger: {run(cfg)['md']}")


if __name__ == "__main__":
    main()

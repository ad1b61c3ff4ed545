"""What caps each level of a finished study's policies (issue 31): the low level with the oracle's
skill, the high level alone (on the demos' states, and in its own closed loop), and chaining, per seed.

    bash .ci/uv run python recipes/diagnose_policies.py --preset standard
    bash .ci/uv run python recipes/diagnose_policies.py --preset quick --episodes_per_task=10

Reads the study at ``--output_dir`` (every stage must be finished: ``train_lisa_kisa.py`` with the
same flags; with ``--arm``, that arm of ``ab_policy_levers.py`` too) and writes ``diagnostics/`` in the
study's (or the arm's) folder: ``diagnostics.json``, ``results.md`` and
``low_level.png`` (per-task success of the low level with the oracle's skill beside what the whole
policy achieved on that task in the study's evaluation).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from dataclasses import dataclass, field  # noqa: E402

from kisa_lerobot.cli import ConfigError, command  # noqa: E402
from kisa_lerobot.study.config import StudyConfig  # noqa: E402


@dataclass
class DiagnoseConfig(StudyConfig):
    diagnose_methods: list[str] = field(default_factory=lambda: ["lisa_gt"])
    """LISA methods trained on annotations whose levels are measured (chaining is measured for every
    method the study evaluated)."""
    episodes_per_task: int = 20
    """One-task episodes per task for the low level with the oracle's skill."""
    max_demo_episodes: int = 200
    """Policy demos the high level is scored on."""
    arm: str = ""
    """Diagnose the runs of this ``ab_policy_levers.py`` arm (``<output_dir>/ab_policy_levers/<arm>/``)
    instead of the study's own."""
    closed_loop_chains: int = 30
    """The study's evaluation chains (the first N) rolled out again to score the high level's choices
    in its own closed loop, per instruction mode and phrasing (0: skip)."""


def _plot(tasks, oracle, whole, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    x = np.arange(len(tasks))
    fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(tasks)), 3.6))
    for i, (label, values) in enumerate(
        (("low level, oracle skill", oracle), ("whole policy, in chains", whole))
    ):
        means = [np.nanmean(values[t]) if values[t] else np.nan for t in tasks]
        stds = [np.nanstd(values[t]) if values[t] else 0 for t in tasks]
        ax.bar(x + (i - 0.5) * 0.38, means, 0.38, yerr=stds, label=label, capsize=2)
    ax.set_xticks(x, [t.replace("_", " ") for t in tasks], rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8)
    ax.set_title("Per-task success, mean ± std over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(cfg: DiagnoseConfig) -> dict:
    import json
    from pathlib import Path

    import numpy as np

    from kisa_lerobot.sim.playtable.chain_files import load_chains
    from kisa_lerobot.sim.playtable.tasks import TASKS, task_set
    from kisa_lerobot.study.config import resolve
    from kisa_lerobot.study.diagnostics import (
        JOINT_TASKS,
        closed_loop_skill_choice,
        conditional_success,
        high_level_accuracy,
        oracle_skill_chains,
        oracle_skill_success,
        scene_state_bound,
    )

    r = resolve(cfg)
    root = Path(r.output_dir)
    tasks = list(task_set(r.task_set))
    runs = root / "ab_policy_levers" / cfg.arm if cfg.arm else root
    if not (runs / "policies").is_dir():
        raise ConfigError(
            f"No trained policies under {runs}: run ab_policy_levers.py --arms='[{cfg.arm}]' with the same flags "
            "first, or leave --arm empty for the study's own runs."
        )
    out = runs / "diagnostics"
    out.mkdir(parents=True, exist_ok=True)
    doc: dict = {
        "chaining": {},
        "oracle_skill": {},
        "oracle_chains": {},
        "study_subtask": {},
        "high_level": {},
        "closed_loop": {},
        "tasks": tasks,
    }
    all_chains = load_chains(root / "eval_chains" / "chains.json")
    doc["scene_state_bound"] = scene_state_bound(all_chains)
    chains = all_chains[: cfg.closed_loop_chains]
    whole: dict[str, list[float]] = {t: [] for t in tasks}
    for mode in r.instruction_modes:
        for m in r.methods:
            for seed in range(r.policy_seeds):
                res = json.loads((runs / "eval" / mode / m / f"seed{seed}" / "result.json").read_text())
                doc["chaining"].setdefault(mode, {}).setdefault(m, []).append(conditional_success(res))
                if m in cfg.diagnose_methods and mode == "subtask":
                    doc["study_subtask"].setdefault(m, []).append(res["avg_len"])
                    for t in tasks:
                        if res["task_attempts"].get(t):
                            whole[t].append(res["task_successes"][t] / res["task_attempts"][t])
    demos = root / "demos" / "policy" / "data" / "train"
    gt = root / "policy_data" / "ground_truth" / "data"
    oracle: dict[str, list[float]] = {t: [] for t in tasks}
    for m in cfg.diagnose_methods:
        for seed in range(r.policy_seeds):
            ckpt = runs / "policies" / m / f"seed{seed}" / "train"
            per_task = oracle_skill_success(
                ckpt / "checkpoints" / "last" / "pretrained_model",
                tasks,
                cfg.episodes_per_task,
                seed=r.eval_seed + seed,
                num_envs=r.eval_envs,
                progress=r.progress,
            )
            doc["oracle_skill"].setdefault(m, []).append(per_task)
            for t in per_task:
                oracle[t].append(per_task[t]["rate"])
            doc["oracle_chains"].setdefault(m, []).append(
                oracle_skill_chains(
                    ckpt / "checkpoints" / "last" / "pretrained_model",
                    all_chains,
                    seed=r.eval_seed,
                    num_envs=r.eval_envs,
                    progress=r.progress,
                )
            )
            doc["high_level"].setdefault(m, []).append(
                high_level_accuracy(
                    ckpt / "checkpoints" / "last" / "pretrained_model",
                    gt,
                    demos / "meta" / "playtable_episodes.json",
                    cfg.max_demo_episodes,
                )
            )
            for mode in r.instruction_modes if chains else ():
                for phrasing in ("eval", "train"):
                    doc["closed_loop"].setdefault(m, {}).setdefault(f"{mode}/{phrasing}", []).append(
                        closed_loop_skill_choice(
                            ckpt / "checkpoints" / "last" / "pretrained_model",
                            chains,
                            mode,
                            phrasing,
                            seed=r.eval_seed,
                            num_envs=r.eval_envs,
                            progress=r.progress,
                        )
                    )
    (out / "diagnostics.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    _plot(tasks, oracle, whole, out / "low_level.png")

    def pm(values, scale: float = 100, digits: int = 1) -> str:
        v = np.asarray(values, dtype=float)
        if not v.size:
            return "n/a"
        sd = np.nanstd(v, ddof=1 if len(v) > 1 else 0)
        return f"{scale * np.nanmean(v):.{digits}f} ± {scale * sd:.{digits}f}"

    def pm1(values) -> str:
        return pm(values, scale=1, digits=2)

    lines = ["## Policy diagnostics (issue 31)", "", "### Chaining: success at subtask k given k - 1 (%)", ""]
    lines += ["| mode | method | k=1 | 2 | 3 | 4 | 5 |", "|---|---|---|---|---|---|---|"]
    for mode, per_method in doc["chaining"].items():
        for m, rows in per_method.items():
            cells = [pm([row[k] for row in rows]) for k in range(5)]
            lines.append(f"| {mode} | {m} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "### Low level with the oracle's skill vs the whole policy (subtask mode), per task (%)",
        "",
    ]
    lines += ["| task | category | oracle skill | whole policy |", "|---|---|---|---|"]
    for t in tasks:
        cells = [pm(v) if v else "n/a" for v in (oracle[t], whole[t])]
        lines.append(f"| {t} | {TASKS[t].category} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"### The study's {len(all_chains)} chains with the oracle's skill at every decision (subtask mode)",
        "",
        "A joint task from an end of its range, or part-way (a previous subtask of the chain stopped where "
        "the oracle saw it done): successes / attempts over the seeds.",
        "",
    ]
    joint = list(JOINT_TASKS)
    lines += ["| method | avg len, oracle's skill | avg len, the study | "]
    lines[-1] += " | ".join(f"{t}: end / part-way" for t in joint) + " |"
    lines += ["|---|---|---|" + "---|" * len(joint)]
    for m, rows in doc["oracle_chains"].items():
        cells = []
        for t in joint:
            k_end, n_end, k_mid, n_mid = (
                sum(row["joint_start"][t][pos][i] for row in rows)
                for pos in ("end", "part-way")
                for i in (0, 1)
            )
            cells.append(f"{k_end}/{n_end} / {k_mid}/{n_mid}")
        lines.append(
            f"| {m} | {pm1([row['avg_len'] for row in rows])} | {pm1(doc['study_subtask'].get(m, []))} | "
            + " | ".join(cells)
            + " |"
        )
    lines += [
        "",
        "How far short of its oracle's threshold a failed joint attempt left the joint (median mm, failed "
        "attempts): a few mm is a low level that stops just short, the whole threshold one that never "
        "moved it.",
        "",
        "| method | " + " | ".join(f"{t}: end / part-way" for t in joint) + " |",
        "|---|" + "---|" * len(joint),
    ]
    for m, rows in doc["oracle_chains"].items():
        cells = []
        for t in joint:
            pair = []
            for pos in ("end", "part-way"):
                gaps = [g for row in rows for g in row["joint_shortfall"][t][pos]]
                pair.append(f"{1000 * float(np.median(gaps)):.0f} ({len(gaps)})" if gaps else "-")
            cells.append(" / ".join(pair))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += ["", "### High level alone: skill accuracy at decision frames of the policy demos (%)", ""]
    lines += ["| method | chain/train | chain/eval | subtask/train | subtask/eval |", "|---|---|---|---|---|"]
    for m, rows in doc["high_level"].items():
        cells = [
            pm([row[k] for row in rows])
            for k in ("chain/train", "chain/eval", "subtask/train", "subtask/eval")
        ]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    closed = [
        ("avg_len", "avg len", 1),
        ("right_skill_steps", "steps on the subtask's skill", 100),
        ("failed_right_skill", "failed on the right skill", 100),
        ("failed_earlier_clause", "failed: a done clause", 100),
        ("failed_later_clause", "failed: a later clause", 100),
        ("failed_other_skill", "failed: no clause", 100),
        ("handover_steps", "handover (steps)", 1),
        ("handover_never", "never handed over", 100),
    ]
    lines += [
        "",
        f"- Chain mode's ceiling for a high level that reads only the scene's symbolic state: average length "
        f"{doc['scene_state_bound']:.2f} on the study's {len(all_chains)} chains (a perfect low level).",
    ]
    if doc["closed_loop"]:
        lines += ["", f"### High level in its own closed loop, the first {len(chains)} chains (%)", ""]
        lines += ["| method | mode/phrasing | " + " | ".join(c[1] for c in closed) + " |"]
        lines += ["|---|---|" + "---|" * len(closed)]
        for m, per_key in doc["closed_loop"].items():
            for key, rows in per_key.items():
                cells = [
                    f"{scale * np.nanmean([row[k] for row in rows]):.{2 if scale == 1 else 0}f}"
                    for k, _, scale in closed
                ]
                lines.append(f"| {m} | {key} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        f"- {r.preset} study at {runs}: {r.policy_episodes} policy demos, {r.policy_steps} steps; oracle skill: "
        f"{cfg.episodes_per_task} one-task episodes per task and seed; mean ± std over {r.policy_seeds} seeds."
    )
    (out / "results.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return {"md": out / "results.md", "png": out / "low_level.png", "json": out / "diagnostics.json"}


@command("diagnose_policies.py")
def main(cfg: DiagnoseConfig) -> None:
    print(f"diagnostics: {run(cfg)['md']}")


if __name__ == "__main__":
    main()

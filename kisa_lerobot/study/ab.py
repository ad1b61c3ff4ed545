"""A/Bs of policy settings beside a study: arms of lerobot-train flags on the study's own data.

An arm is a set of ``--policy.*`` (or other lerobot-train) flags and a training budget relative to
the preset's (``steps``: a cheaper step buys more steps in the same wall time). Every arm trains the
given methods once per policy seed on the study's policy data and is evaluated on its chains in each
instruction mode; the study's stages (demos, chains, policy data) are reused from the same
``output_dir``, and every arm's stages resume and refuse to mix configs like the study's. The
wall time of each training run is recorded, so arms are compared at the time they cost.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kisa_lerobot.study.config import Resolved


@dataclass(frozen=True)
class Arm:
    flags: tuple[str, ...] = ()
    """lerobot-train flags added to every run of the arm."""
    steps: float = 1.0
    """Training steps, times the preset's ``policy_steps``."""
    only: tuple[str, ...] = ()
    """The methods whose flags these are (e.g. a LISA-only ``--policy.*`` field); () = every method."""

    def applies(self, method: str) -> bool:
        return not self.only or method in self.only

    def steps_for(self, policy_steps: int) -> int:
        return max(1, int(round(policy_steps * self.steps)))


@dataclass
class ArmResults:
    """{mode: {row label: {seed: result.json}}}, and the training seconds of each row's runs."""

    files: dict[str, dict[str, dict[int, Path]]]
    train_s: dict[str, list[float]]
    steps: dict[str, int]


def arm_runs(
    r: Resolved,
    root: Path,
    data: dict,
    chains: Path,
    methods: Sequence[str],
    arms: Mapping[str, Arm],
    folder: str,
    label: Callable[[str, str], str] = lambda arm, method: f"{method}:{arm}",
    study_arm: bool = True,
) -> ArmResults:
    """Train and evaluate every (arm, method) under ``root / folder / arm``. With ``study_arm`` an arm
    equal to ``Arm()`` is the study itself: its runs and evaluations are the study's own
    (``policies/``, ``eval/``)."""
    from kisa_lerobot.study import pipeline as study

    files: dict[str, dict] = {}
    train_s: dict[str, list[float]] = {}
    steps: dict[str, int] = {}
    for name, arm in arms.items():
        n = arm.steps_for(r.policy_steps)
        ra = Resolved({**r.values, "policy_steps": n})
        base = "" if study_arm and arm == Arm() else f"{folder}/{name}/"
        ran = [m for m in methods if arm.applies(m)]
        if not ran:
            continue
        trained = study.stage_policies(ra, root, data, ran, arm.flags, folder=f"{base}policies")
        evals = study.stage_eval(ra, root, chains, trained, folder=f"{base}eval")
        for method in ran:
            row = label(name, method)
            steps[row] = n
            train_s[row] = [
                _train_seconds(root / f"{base}policies" / method / f"seed{s}") for s in trained[method]
            ]
            for mode, per_method in evals.items():
                files.setdefault(mode, {})[row] = per_method[method]
    return ArmResults(files, train_s, steps)


def _train_seconds(stage_dir: Path) -> float:
    doc = json.loads((stage_dir / "stage_config.json").read_text(encoding="utf-8"))
    return float(doc.get("result", {}).get("train_s", float("nan")))


def write_arm_results(
    results: ArmResults, out: Path, title: str, notes: Sequence[str], mode_titles: Mapping[str, str]
) -> dict[str, Path]:
    """results.md (a table per mode, each row's training budget), results.csv, results.png, and
    budget.json (each row's steps and training wall times: what a learning curve over steps or wall
    time reads, benchmarks/plot_policy_steps.py)."""
    from kisa_lerobot.study.results import bar_plot, markdown_table, summarise_methods, write_csv

    labels = {row: row for row in results.steps}
    groups = {mode: summarise_methods(per_row, labels) for mode, per_row in results.files.items()}
    budget = [
        f"`{row}`: {results.steps[row]} steps, training {np.nanmedian(s):.0f} s a run (median of {len(s)})"
        for row, s in results.train_s.items()
    ]
    text = f"## {title}\n\n" + "\n".join(markdown_table(groups[m], mode_titles[m]) for m in groups)
    text += "\n" + "\n".join(f"- {n}" for n in [*notes, *budget]) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text, encoding="utf-8")
    write_csv(groups, out / "results.csv")
    bar_plot(groups, out / "results.png", title=title)
    budget_doc = {
        row: {"steps": results.steps[row], "train_s": [float(x) for x in results.train_s.get(row, [])]}
        for row in results.steps
    }
    (out / "budget.json").write_text(json.dumps(budget_doc, indent=1) + "\n", encoding="utf-8")
    print(text)
    return {
        "md": out / "results.md",
        "csv": out / "results.csv",
        "png": out / "results.png",
        "budget": out / "budget.json",
    }

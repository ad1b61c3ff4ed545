"""A policy learning curve over training steps, from a finished ``recipes/ab_policy_levers.py`` run
whose arms differ only in their step budget (``default``, ``steps_x2``, ``steps_x5``, ...).

Why: whether more training moves the policies is the first question before any other lever, and
the A/B already trains and evaluates those arms on the study's data; this reads its ``results.csv``
(average length per instruction mode, method and arm) and ``budget.json`` (steps and training wall
time per row) and writes the curve as a PNG and a CSV with one row per (mode, method, steps).

    .venv/bin/python benchmarks/plot_policy_steps.py \\
        --ab_dir=outputs/lisa_kisa_study/standard/ab_policy_levers --out=docs/figures/policy_steps_curve \\
        --arms=default,steps_x2,steps_x5
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import statistics
from collections import defaultdict
from pathlib import Path


def curve_rows(ab_dir: Path, arms: list[str] | None = None) -> list[dict]:
    """One row per (mode, method, arm) of the A/B; ``arms``: only those (None: every arm)."""
    budget = json.loads((ab_dir / "budget.json").read_text())
    rows = []
    for r in csv.DictReader((ab_dir / "results.csv").open()):
        method, _, arm = r["method"].partition(":")
        if r["method"] not in budget or (arms is not None and arm not in arms):
            continue
        rows.append(
            {
                "instruction_mode": r["instruction_mode"],
                "method": method,
                "arm": arm,
                "steps": budget[r["method"]]["steps"],
                "train_s_median": statistics.median(budget[r["method"]]["train_s"] or [float("nan")]),
                "num_seeds": int(r["num_seeds"]),
                "sr1_mean": float(r["sr1_mean"]),
                "avg_len_mean": float(r["avg_len_mean"]),
                "avg_len_std": float(r["avg_len_std"] or "nan"),
            }
        )
    return sorted(rows, key=lambda x: (x["instruction_mode"], x["method"], x["steps"]))


def _family(arm: str) -> str:
    """The settings an arm changes besides its steps (one curve each): ``width64_steps_x2`` ->
    `` (width64)``; the study's own and pure step arms -> ``""``."""
    rest = re.sub(r"_?steps_x[\d.]+$", "", arm)
    return "" if rest in ("", "default") else f" ({rest})"


def plot(rows: list[dict], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = sorted({r["instruction_mode"] for r in rows}, key=lambda m: m != "subtask")
    fig, axes = plt.subplots(1, len(modes), figsize=(5.5 * len(modes), 4), squeeze=False)
    for ax, mode in zip(axes[0], modes, strict=True):
        series = defaultdict(list)
        for r in rows:
            if r["instruction_mode"] == mode:
                series[r["method"] + _family(r["arm"])].append(r)
        for method, pts in series.items():
            ax.errorbar(
                [p["steps"] for p in pts],
                [p["avg_len_mean"] for p in pts],
                yerr=[0.0 if math.isnan(p["avg_len_std"]) else p["avg_len_std"] for p in pts],
                marker="o",
                capsize=3,
                label=method,
            )
        ax.set_xscale("log")
        ax.set_xlabel("lerobot-train steps (batch of the preset)")
        ax.set_ylabel("average length (of 5)")
        ax.set_title(f"{mode} mode")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ab_dir", type=Path, required=True, help="the A/B's folder (ab_policy_levers)")
    ap.add_argument("--out", type=Path, required=True, help="output stem: OUT.png and OUT.csv")
    ap.add_argument(
        "--arms",
        default=None,
        help="comma-separated arms to plot (default: every arm); arms that change more than the steps "
        "get a curve of their own",
    )
    args = ap.parse_args()
    rows = curve_rows(args.ab_dir, args.arms.split(",") if args.arms else None)
    if not rows:
        raise SystemExit(f"no arm of {args.ab_dir / 'results.csv'} is in its budget.json: rerun the A/B")
    out_csv = args.out.with_suffix(".csv")
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    with out_csv.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, args.out.with_suffix(".png"))
    for r in rows:
        print(
            f"{r['instruction_mode']:8s} {r['method']:8s} {r['steps']:6d} steps: "
            f"avg len {r['avg_len_mean']:.2f} (first subtask {r['sr1_mean']:.0f} %, "
            f"training {r['train_s_median']:.0f} s)"
        )
    print(f"wrote {out_csv} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()

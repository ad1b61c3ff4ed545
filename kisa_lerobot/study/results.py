"""The Table-4-style summary: success at 1..5 chained instructions and average length, mean ± std
over policy seeds, as markdown, CSV and a bar plot, per instruction mode.

Inputs are per-(method, seed) evaluation JSONs written by ``EvalResult.to_json`` (all on the same
chains and env seeds), so the table can be rebuilt from disk at any time.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

COLUMNS = ("sr1", "sr2", "sr3", "sr4", "sr5", "avg_len")
PAPER_TABLE4 = {  # CALVIN, paper Table 4 (success % at 1..5, average length); for reference only
    "lcbc": (34.2, 6.8, 1.1, 0.2, 0.1, 0.4),
    "lisa": (55.4, 41.7, 26.2, 15.4, 9.3, 2.2),
    "lisa_weak": (51.2, 33.9, 23.1, 14.9, 7.5, 1.9),
    "lisa_kisa": (82.5, 61.0, 47.8, 30.1, 17.6, 2.7),
}


@dataclass
class MethodSummary:
    method: str
    label: str
    seeds: list[int]
    values: dict[str, list[float]]  # column -> one value per seed

    def mean(self, col: str) -> float:
        return float(np.mean(self.values[col]))

    def std(self, col: str) -> float:
        """Sample standard deviation over seeds (0 with a single seed)."""
        v = self.values[col]
        return float(np.std(v, ddof=1)) if len(v) > 1 else 0.0


def row_of(result_doc: Mapping) -> dict[str, float]:
    """Success at 1..5 in percent and average length from an EvalResult JSON document."""
    sr = list(result_doc["success_at"])
    if len(sr) != 5:
        raise ValueError(f"Expected success at 1..5 (5-chains), got {len(sr)} values.")
    row = {f"sr{k + 1}": 100.0 * float(v) for k, v in enumerate(sr)}
    row["avg_len"] = float(result_doc["avg_len"])
    return row


def summarise_methods(
    eval_files: Mapping[str, Mapping[int, str | Path]], labels: Mapping[str, str]
) -> list[MethodSummary]:
    """``eval_files[method][seed]`` = EvalResult JSON path -> one summary per method (input order)."""
    out = []
    for method, per_seed in eval_files.items():
        if not per_seed:
            raise ValueError(f"No evaluation results for {method!r}.")
        seeds = sorted(per_seed)
        rows = [row_of(json.loads(Path(per_seed[s]).read_text(encoding="utf-8"))) for s in seeds]
        values = {c: [r[c] for r in rows] for c in COLUMNS}
        out.append(MethodSummary(method, labels.get(method, method), seeds, values))
    return out


def _cell(s: MethodSummary, col: str) -> str:
    digits = 2 if col == "avg_len" else 1
    return f"{s.mean(col):.{digits}f} ± {s.std(col):.{digits}f}"


def markdown_table(summaries: Sequence[MethodSummary], title: str = "", notes: Sequence[str] = ()) -> str:
    lines = [f"### {title}", ""] if title else []
    lines.append("| Method | seeds | 1 | 2 | 3 | 4 | 5 | Avg. Len. |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for s in summaries:
        cells = [_cell(s, c) + ("%" if c != "avg_len" else "") for c in COLUMNS]
        lines.append(f"| {s.label} | {len(s.seeds)} | " + " | ".join(cells) + " |")
    if notes:
        lines.append("")
        lines.extend(f"- {n}" for n in notes)
    return "\n".join(lines) + "\n"


def write_csv(groups: Mapping[str, Sequence[MethodSummary]], path: str | Path) -> Path:
    """One row per (instruction mode, method): `groups[mode]` = that mode's summaries."""
    path = Path(path)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "instruction_mode",
                "method",
                "label",
                "num_seeds",
                *[f"{c}_{k}" for c in COLUMNS for k in ("mean", "std")],
            ]
        )
        for mode, summaries in groups.items():
            for s in summaries:
                w.writerow(
                    [
                        mode,
                        s.method,
                        s.label,
                        len(s.seeds),
                        *[f"{x:.4f}" for c in COLUMNS for x in (s.mean(c), s.std(c))],
                    ]
                )
    return path


def bar_plot(groups: Mapping[str, Sequence[MethodSummary]], path: str | Path, title: str = "") -> Path:
    """One row of panels per instruction mode (`groups[mode]` = its summaries): success rate at 1..5
    per method (mean, std error bars) on the left, average length on the right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    rows = len(groups)
    fig, axes = plt.subplots(
        rows, 2, figsize=(12, 4.2 * rows), gridspec_kw={"width_ratios": [3, 1.3]}, squeeze=False
    )
    for (mode, summaries), (ax1, ax2) in zip(groups.items(), axes, strict=True):
        _bars(summaries, ax1, ax2, mode)
    every = [s for summaries in groups.values() for s in summaries]
    seeds = "/".join(str(k) for k in sorted({len(s.seeds) for s in every}))
    fig.suptitle(title or f"Playtable, CALVIN protocol: mean ± std over {seeds} policy seed(s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _bars(summaries: Sequence[MethodSummary], ax1, ax2, mode: str) -> None:
    import matplotlib.pyplot as plt

    n = len(summaries)
    width = 0.8 / max(n, 1)
    x = np.arange(5)
    colors = plt.get_cmap("tab10")(np.arange(n))
    for i, s in enumerate(summaries):
        means = [s.mean(f"sr{k}") for k in range(1, 6)]
        stds = [s.std(f"sr{k}") for k in range(1, 6)]
        ax1.bar(
            x + (i - (n - 1) / 2) * width, means, width, yerr=stds, capsize=2, label=s.label, color=colors[i]
        )
    ax1.set_xticks(x, [f"{k}" for k in range(1, 6)])
    ax1.set_xlabel("tasks completed in a row (chain of 5)")
    ax1.set_ylabel("success rate (%)")
    ax1.set_title(f"{mode} instructions", fontsize=10)
    ax1.set_ylim(0, 100)
    ax1.legend(fontsize=8, loc="upper right")
    ax1.grid(axis="y", alpha=0.3)
    bars = ax2.bar(
        np.arange(n),
        [s.mean("avg_len") for s in summaries],
        yerr=[s.std("avg_len") for s in summaries],
        capsize=3,
        color=colors,
    )
    ax2.set_xticks(np.arange(n), [s.label.replace(" (", "\n(") for s in summaries], rotation=90, fontsize=7)
    ax2.set_ylabel("average length (of 5)")
    ax2.set_ylim(
        0, max(1.0, 1.15 * max((s.mean("avg_len") + s.std("avg_len") for s in summaries), default=1))
    )
    ax2.grid(axis="y", alpha=0.3)
    for bar, s in zip(bars, summaries, strict=True):  # the numbers, also readable when bars are ~0
        ax2.annotate(
            f"{s.mean('avg_len'):.2f}",
            (bar.get_x() + bar.get_width() / 2, bar.get_height() + s.std("avg_len")),
            xytext=(0, 3),
            textcoords="offset points",
            ha="center",
            fontsize=8,
        )

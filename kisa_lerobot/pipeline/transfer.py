"""Zero-shot transfer over several test splits: the paper's Table 2 and Figure 5.

``kisa-eval --test_roots='[L1=.../l1/test,L2=.../l2/test,L3=.../l3/test]'`` trains KISA and FT- once
per seed on the training split (peaks chosen on its validation split, as for Table 1) and scores
every method on every test split with no retraining and no look at any test split; UVD and KTS are
deterministic and untrained. Each method's figure on a split is the mean over that split's episodes
per seed, reported as mean ± std over seeds. The horizon plot pools the episodes of the splits named
in ``horizon_splits`` (default: every split) by the number of subtasks in their chain.

Outputs in ``output_dir``: ``table2.md`` (strict F1, paper-compatible F1 and top-1 per split, then
every metric per split and method), ``table2.csv`` (one row per split and method), ``horizon.png`` and
``horizon.csv`` (F1 and top-1 against the number of subtasks, one line per method),
``results.json`` (per seed and per episode) and ``checkpoints/`` (one KISA checkpoint per seed).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from kisa_lerobot.baselines.kts import kts_segment
from kisa_lerobot.baselines.uvd import uvd_segment
from kisa_lerobot.cli import ConfigError
from kisa_lerobot.metrics import mirror_partners
from kisa_lerobot.model.inference import segment_from_similarity
from kisa_lerobot.pipeline.checkpoint import check_library
from kisa_lerobot.pipeline.episodes import vision_only
from kisa_lerobot.pipeline.evaluation import (
    METRICS,
    MethodResult,
    _cell,
    _json_default,
    check_output_dir,
    fit_ft_baseline,
    train_kisa_variant,
)
from kisa_lerobot.pipeline.predict import (
    similarity_curves,
    to_native,
)
from kisa_lerobot.pipeline.refinement import FittedRefiner
from kisa_lerobot.pipeline.training import (
    preflight,
    prepare_training_data,
    resolve_device,
)

METHODS = (
    ("kisa", "KISA"),
    ("kisa_refined", "KISA + offline refiner"),  # left out when trained with the refiner off
    ("ft", "FT-"),
    ("uvd", "UVD"),
    ("kts", "KTS"),
)


def _methods(results: dict) -> list[tuple[str, str]]:
    """The METHODS every split's results hold, in table order."""
    return [(k, label) for k, label in METHODS if all(k in by_method for by_method in results.values())]


HEADLINE = (
    ("strict_f1_100", "Strict F1 @100 (%) ↑"),
    ("f1_100", "Paper-compatible F1 @100 (%) ↑"),
    ("top1", "Top-1 (%) ↑"),
)


@dataclass
class TestSplit:
    name: str
    root: Path
    episodes: list
    scene: dict = field(default_factory=dict)  # meta/playtable_scene.json of a Playtable split

    def describe(self) -> str:
        s = self.scene
        if not s:
            return f"`{self.root}`"
        comps = s.get("required_compositions") or []
        return (
            f"`{self.root}`: variation `{s.get('variation')}`, embodiment `{s.get('embodiment')}`, "
            f"{s.get('min_tasks')}-{s.get('max_tasks')} tasks, seed {s.get('seed')}"
            + (f", every demo holds one of {len(comps)} held-out task pairs" if comps else "")
        )


def parse_test_roots(items: list[str]) -> list[tuple[str, Path]]:
    """``NAME=PATH`` or ``PATH`` entries -> (name, path); a bare path is named by its folder (its
    parent's name when the folder is a generated split's ``test`` / ``train``)."""
    out = []
    for item in items:
        name, sep, path = str(item).partition("=")
        if not sep:
            path = name
            p = Path(path)
            name = p.parent.name if p.name in ("test", "train") else p.name
        if not name or not path:
            raise ConfigError(f"test_roots entry {item!r}: use NAME=PATH or PATH.")
        out.append((name.strip(), Path(path.strip())))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"test_roots names must differ, got {names}; name them with NAME=PATH.")
    return out


def load_test_split(name, root, library, vision_encoder, tcfg, sampling, cache) -> TestSplit:
    from kisa_lerobot.data import open_dataset, read_annotations, read_skill_library
    from kisa_lerobot.pipeline.episodes import load_labelled_episodes

    ds = open_dataset(None, root=root)
    check_library(library, read_skill_library(ds.root))
    truth = read_annotations(ds, library)
    episodes = load_labelled_episodes(
        ds, truth, vision_encoder, tcfg.camera_key, sampling, cache, None, tcfg.loop.progress, tcfg.state_keys
    )
    if not episodes:
        raise ConfigError(f"No usable labelled episode in the test split {name} ({root}).")
    scene_file = Path(root) / "meta" / "playtable_scene.json"
    scene = json.loads(scene_file.read_text(encoding="utf-8")) if scene_file.exists() else {}
    return TestSplit(name, Path(root).resolve(), episodes, scene)


def _score(res: MethodResult, preds, split: TestSplit, with_skills: bool, mirror_of: np.ndarray) -> None:
    res.add_run(preds, split.episodes, with_skills, mirror_of)


def _peak_predictions(sims, peak, episodes):
    return [
        to_native(segment_from_similarity(s, peak), e.indices, e.length)
        for s, e in zip(sims, episodes, strict=True)
    ]


def run_transfer(cfg, vision_encoder=None, text_encoder=None) -> dict[str, Any]:
    """Train KISA and FT- once per seed, score every method on every split of ``cfg.test_roots``."""
    from kisa_lerobot.encoders.cache import EmbeddingCache
    from kisa_lerobot.encoders.sampling import FrameSampling
    from kisa_lerobot.pipeline.training import build_encoders

    if not cfg.seeds:
        raise ConfigError("seeds is empty; give at least one training seed, e.g. --seeds='[0,1,2]'.")
    roots = parse_test_roots(cfg.test_roots)
    horizon = list(cfg.horizon_splits) if cfg.horizon_splits else [n for n, _ in roots]
    unknown = sorted(set(horizon) - {n for n, _ in roots})
    if unknown:
        raise ConfigError(
            f"horizon_splits names {unknown}, which are not test_roots names {[n for n, _ in roots]}."
        )
    preflight(cfg.train, *(str(r) for _, r in roots))  # roots and camera keys, before any encoder loads
    out = Path(cfg.output_dir)
    check_output_dir(out, cfg)
    out.mkdir(parents=True, exist_ok=True)
    tcfg = cfg.train
    if tcfg.torch_threads:
        torch.set_num_threads(tcfg.torch_threads)
    device = resolve_device(tcfg.device)
    if vision_encoder is None or text_encoder is None:
        v, t = build_encoders(tcfg, device)
        vision_encoder, text_encoder = vision_encoder or v, text_encoder or t

    data = prepare_training_data(tcfg, vision_encoder, text_encoder)
    sampling = FrameSampling(stride=tcfg.stride, num_frames=tcfg.num_frames)
    cache = EmbeddingCache(tcfg.cache_dir) if tcfg.cache_dir else None
    splits = [
        load_test_split(n, r, data.library, vision_encoder, tcfg, sampling, cache)
        for n, r in tqdm(roots, desc="test splits", disable=not tcfg.loop.progress)
    ]
    text = data.text_embeddings
    mirror_of = mirror_partners(data.library.names)
    results = {s.name: {k: MethodResult(label, "table2") for k, label in METHODS} for s in splits}

    for seed in tqdm(cfg.seeds, desc="KISA seeds", disable=not tcfg.loop.progress):
        trained = train_kisa_variant(
            tcfg, "kisa", int(seed), data, text, vision_encoder, text_encoder, out, device, cfg.resume
        )
        for split in splits:
            sims = similarity_curves(trained.module, split.episodes, text, device)
            _score(
                results[split.name]["kisa"],
                _peak_predictions(sims, trained.checkpoint.peak, split.episodes),
                split,
                True,
                mirror_of,
            )
            if trained.checkpoint.has_refiner:
                fitted = FittedRefiner.from_checkpoint(trained.checkpoint, device)
                preds = [fitted.segment(e) for e in split.episodes]
                _score(results[split.name]["kisa_refined"], preds, split, True, mirror_of)

    # FT- reads the frame features only (like UVD and KTS), as in kisa-eval's Table 1
    for seed in tqdm(cfg.seeds, desc="FT- seeds", disable=not tcfg.loop.progress):
        aligner, peak = fit_ft_baseline(
            replace(cfg.ft, seed=int(seed)), tcfg, data, text, int(text_encoder.dim)
        )
        for split in splits:
            sims = similarity_curves(aligner.model, vision_only(split.episodes), text)
            preds = _peak_predictions(sims, peak, split.episodes)
            _score(results[split.name]["ft"], preds, split, True, mirror_of)

    for split in splits:
        for key, fn in (
            ("uvd", lambda e: uvd_segment(e.embeddings.numpy(), cfg.uvd)),
            ("kts", lambda e: kts_segment(e.embeddings.numpy(), cfg.kts)),
        ):
            preds = [to_native(fn(e), e.indices, e.length) for e in split.episodes]
            _score(results[split.name][key], preds, split, False, mirror_of)
            results[split.name][key].note = "deterministic; names no skills"

    if not any(results[s.name]["kisa_refined"].per_seed for s in splits):  # trained without one
        for s in splits:
            del results[s.name]["kisa_refined"]
    meta = {
        "train_root": data.info["dataset_root"],
        "train_episodes": len(data.train),
        "val_episodes": len(data.val),
        "seeds": list(cfg.seeds),
        "camera_key": tcfg.camera_key,
        "vision_encoder": vision_encoder.name,
        "text_encoder": text_encoder.name,
        "sampling": sampling.id,
        "steps": tcfg.loop.steps,
        "splits": {
            s.name: {"root": str(s.root), "episodes": len(s.episodes), "scene": s.scene} for s in splits
        },
        "horizon_splits": horizon,
    }
    write_transfer_tables(out, splits, results, meta)
    curves = horizon_curves([s for s in splits if s.name in horizon], results)
    write_horizon(out, curves, horizon)
    (out / "results.json").write_text(
        json.dumps(
            {
                "meta": meta,
                "splits": {
                    s: {
                        k: {
                            "name": r.name,
                            "note": r.note,
                            "per_seed": r.per_seed,
                            "per_episode": r.per_episode,
                        }
                        for k, r in res.items()
                    }
                    for s, res in results.items()
                },
                "horizon": curves,
            },
            indent=1,
            default=_json_default,
        )
        + "\n",
        encoding="utf-8",
    )
    return {"output_dir": out, "results": results, "meta": meta, "horizon": curves}


def write_transfer_tables(out: Path, splits: list[TestSplit], results: dict, meta: dict) -> None:
    names = [s.name for s in splits]
    lines = [
        "# Zero-shot transfer — Table 2 (trained once, never on a test split)",
        "",
        f"Trained on `{meta['train_root']}` ({meta['train_episodes']} episodes, peaks chosen on "
        f"{meta['val_episodes']} validation episodes), seeds {meta['seeds']}, {meta['steps']} steps; camera(s) "
        f"`{meta['camera_key']}`; encoders `{meta['vision_encoder']}` / `{meta['text_encoder']}`; sampling "
        f"`{meta['sampling']}`. Mean over a split's episodes per seed, then mean ± std over seeds (UVD and KTS "
        "are deterministic: one run, and name no skills). Strict = interior keyframes only (the episode's "
        "last frame dropped from both lists); paper-compatible = every keyframe.",
        "",
        "Splits:",
        "",
        *[f"- **{s.name}** ({len(s.episodes)} episodes): {s.describe()}" for s in splits],
        "",
    ]
    for key, title in HEADLINE:
        scale, digits = next((sc, d) for k, _, sc, d in METRICS if k == key)
        lines += [f"## {title}", "", "| Method | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for mkey, label in _methods(results):
            cells = [_cell(results[n][mkey].summary(), key, scale, digits) for n in names]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        "## Every metric, per split",
        "",
        "| Split | Method | " + " | ".join(m[1] for m in METRICS) + " | Runs |",
        "|" + "---|" * (len(METRICS) + 3),
    ]
    for n in names:
        for mkey, label in _methods(results):
            r = results[n][mkey]
            cells = [_cell(r.summary(), k, sc, d) for k, _, sc, d in METRICS]
            lines.append(f"| {n} | {label} | " + " | ".join(cells) + f" | {len(r.per_seed)} |")
    lines.append("")
    (out / "table2.md").write_text("\n".join(lines), encoding="utf-8")
    with open(out / "table2.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "split",
                "episodes",
                "method",
                "runs",
                *[f"{k}_{s}" for k, *_ in METRICS for s in ("mean", "std")],
            ]
        )
        for s in splits:
            for mkey, label in _methods(results):
                r = results[s.name][mkey]
                summ = r.summary()
                vals = []
                for k, *_ in METRICS:
                    e = summ.get(k)
                    ok = e is not None and math.isfinite(e["mean"])
                    vals += [f"{e['mean']:.6f}" if ok else "n/a", f"{e['std']:.6f}" if ok else "n/a"]
                w.writerow([s.name, len(s.episodes), label, len(r.per_seed), *vals])


HORIZON_METRICS = (("strict_f1_100", "Strict F1 @100 (%)"), ("f1_100", "F1 @100 (%)"), ("top1", "Top-1 (%)"))


def horizon_curves(splits: list[TestSplit], results: dict) -> dict[str, dict]:
    """Per method and number of subtasks K: episodes, and for each metric the mean over the pooled
    episodes with K subtasks per seed, then mean / std over seeds."""
    curves: dict[str, dict] = {}
    for mkey, label in _methods(results):
        by_k: dict[int, list[list[dict]]] = {}
        n_seeds = min(len(results[s.name][mkey].per_episode) for s in splits)
        for seed in range(n_seeds):
            pooled: dict[int, list[dict]] = {}
            for s in splits:
                for ep, row in zip(s.episodes, results[s.name][mkey].per_episode[seed], strict=True):
                    pooled.setdefault(len(ep.truth.segments), []).append(row)
            for k, rows in pooled.items():
                by_k.setdefault(k, []).append(rows)
        entry = {}
        for k in sorted(by_k):
            per_seed = by_k[k]
            e = {"episodes": len(per_seed[0])}
            for m, _ in HORIZON_METRICS:
                seed_means = ([r[m] for r in rows if math.isfinite(r.get(m, math.nan))] for rows in per_seed)
                vals = [float(np.mean(v)) for v in seed_means if v]
                e[m] = (
                    {
                        "mean": float(np.mean(vals)),
                        "std": float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0,
                    }
                    if vals
                    else None
                )
            entry[k] = e
        curves[label] = entry
    return curves


def write_horizon(out: Path, curves: dict, split_names: list[str]) -> Path:
    """``horizon.png`` (strict F1 and top-1 against the number of subtasks, paper-compatible F1
    dashed) and ``horizon.csv``."""
    from kisa_lerobot.pipeline.plots import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    colors = {
        "KISA": "tab:red",
        "KISA + offline refiner": "tab:purple",
        "FT-": "tab:orange",
        "UVD": "tab:blue",
        "KTS": "tab:green",
    }
    ks_all = sorted({k for c in curves.values() for k in c})
    for label, entry in curves.items():
        ks = sorted(entry)
        for ax, (m, dashed) in zip(axes, (("strict_f1_100", "f1_100"), ("top1", None)), strict=True):
            for metric, style in ((m, "-"), (dashed, "--")):
                if metric is None:
                    continue
                pts = [(k, entry[k][metric]) for k in ks if entry[k].get(metric)]
                if not pts:
                    continue
                x = np.array([k for k, _ in pts])
                y = np.array([v["mean"] for _, v in pts]) * 100
                sd = np.array([v["std"] for _, v in pts]) * 100
                name = label if style == "-" else f"{label} (paper-compatible)"
                ax.plot(
                    x,
                    y,
                    style,
                    marker="o" if style == "-" else None,
                    color=colors.get(label),
                    label=name,
                    alpha=1.0 if style == "-" else 0.5,
                )
                if style == "-" and np.any(sd > 0):
                    ax.fill_between(x, y - sd, y + sd, color=colors.get(label), alpha=0.15)
    counts = {k: max((c[k]["episodes"] for c in curves.values() if k in c), default=0) for k in ks_all}
    for ax, title in zip(
        axes, ("F1 @100 (%): strict solid, paper-compatible dashed", "Top-1 (%)"), strict=True
    ):
        ax.set_xticks(ks_all)
        ax.set_xticklabels([f"{k}\n({counts[k]})" for k in ks_all], fontsize=8)
        ax.set_xlabel("subtasks in the chain (episodes)")
        ax.set_ylim(0, 100)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    axes[1].legend(
        handles, labels, fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5)
    )  # off the curves
    fig.suptitle(
        f"Keyframes and skills against the horizon, splits {', '.join(split_names)} (mean ± std over seeds)",
        fontsize=10,
    )
    fig.tight_layout()
    path = out / "horizon.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    with open(out / "horizon.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "method",
                "subtasks",
                "episodes",
                *[f"{m}_{s}" for m, _ in HORIZON_METRICS for s in ("mean", "std")],
            ]
        )
        for label, entry in curves.items():
            for k in sorted(entry):
                vals = []
                for m, _ in HORIZON_METRICS:
                    v = entry[k].get(m)
                    vals += [f"{v['mean']:.6f}", f"{v['std']:.6f}"] if v else ["n/a", "n/a"]
                w.writerow([label, k, entry[k]["episodes"], *vals])
    return path

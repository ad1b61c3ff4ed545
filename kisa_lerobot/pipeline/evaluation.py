"""The evaluation harness: Table 1 (KISA vs UVD / KTS / FT- / raw similarity) and Table 3 (ablation).

Every method sees the same frozen frame embeddings of the same test episodes (read once through the
cache) on the same sampled timeline, and every prediction is mapped back to native frames before it
is scored, so the 100-frame-protocol and native figures are computed from one prediction. Learned
methods (KISA, its ablations, FT-) are trained once per seed on the training split and choose their
peak parameters on the validation split; the test split is only ever scored. Each method's figure is
the mean over test episodes per seed, reported as mean ± std over seeds (UVD and KTS are
deterministic: one run). Where every test episode's task is a chain of library skills (Playtable's
demos), a second table gives KISA aligned to that chain (``kisa-annotate --align_to_task``) beside
the instruction-only reference (the same alignment from the training episodes' durations alone): a
different, easier problem, since the number and order of the segments are given.

Outputs in ``output_dir``: ``table.md`` (both tables), ``table.csv`` (one row per method: mean and
std of every metric), ``results.json`` (per seed and per episode), ``checkpoints/`` (one KISA
checkpoint per seed and ablation) and ``plots/`` (confidence curve + similarity heatmap per plotted
test episode, first seed of full KISA).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from kisa_lerobot.baselines.ft import FrameAligner, FTConfig
from kisa_lerobot.baselines.kts import KTSConfig, kts_segment
from kisa_lerobot.baselines.raw_similarity import raw_similarity_segment
from kisa_lerobot.baselines.uvd import UVDConfig, uvd_segment
from kisa_lerobot.cli import ConfigError, OutputExistsError
from kisa_lerobot.data.ground_truth import NoAnnotationsError
from kisa_lerobot.encoders.embed import split_camera_key
from kisa_lerobot.metrics import aggregate, confusion_counts, mirror_partners
from kisa_lerobot.model.chain_alignment import ChainAlignConfig, DurationPrior, align_chain, parse_chain
from kisa_lerobot.model.inference import segment_from_similarity
from kisa_lerobot.model.losses import paper_loss
from kisa_lerobot.pipeline.checkpoint import check_library
from kisa_lerobot.pipeline.predict import (
    prediction_metrics,
    select_peak_config,
    similarity_curves,
    to_native,
)
from kisa_lerobot.pipeline.refinement import FittedRefiner
from kisa_lerobot.pipeline.training import (
    TrainConfig,
    build_encoders,
    load_finished,
    make_template,
    preflight,
    prepare_training_data,
    resolve_device,
    train_kisa,
)

log = logging.getLogger(__name__)

ALIGNED_ENCODERS = {"clip", "liv"}  # vision + text towers trained into one space
# the default set; "no_history_negatives" also exists, for a training that has them (the paper's loss)
ABLATIONS = ("no_monotonic", "paper_loss", "no_temporal_module")
ABLATION_LABELS = {
    "kisa": "KISA (full)",
    "no_monotonic": "w/o monotonic alignment",
    "paper_loss": "paper's loss (+ history and reversal negatives, alpha 0.1)",
    "no_history_negatives": "w/o history negatives (disjoint history + reversal)",
    "no_temporal_module": "w/o temporal module (per-frame MLP, same losses)",
}
# strict figures (interior keyframes; MAE over F1-matched pairs) first, then the paper-compatible ones
# (every keyframe, the episode's free last frame included; see kisa_lerobot.metrics)
METRICS = (
    ("strict_f1_100", "Strict F1 @100 (%) ↑", 100.0, 1),
    ("strict_mae_100", "Strict MAE @100 ↓", 1.0, 2),
    ("strict_f1_native", "Strict F1 native (%) ↑", 100.0, 1),
    ("number_error", "Number error ↓", 1.0, 2),
    ("f1_100", "F1 @100 (%) ↑", 100.0, 1),
    ("mae_100", "MAE @100 ↓", 1.0, 1),
    ("f1_native", "F1 native (%) ↑", 100.0, 1),
    ("mae_native", "MAE native ↓", 1.0, 1),
    ("top1", "Top-1 (%) ↑", 100.0, 1),
    ("mirror_error", "Mirror error (%) ↓", 100.0, 1),
)


@dataclass
class EvalConfig:
    """``kisa-eval``. ``train`` configures KISA's training (training dataset, validation split,
    encoders, sampling, sizes, loss, steps); the same embeddings serve every method."""

    test_root: str = "outputs/playtable_demos/test"
    # several test splits (NAME=PATH or PATH) for the zero-shot transfer table (pipeline/transfer.py):
    # KISA and FT- trained once per seed, every method scored on each split; test_root, the ablations
    # and the task-aligned table are then not run
    test_roots: list[str] = field(default_factory=list)
    # the test_roots names whose episodes the horizon plot pools (default: all)
    horizon_splits: list[str] | None = None
    output_dir: str = "outputs/kisa/eval"
    train: TrainConfig = field(default_factory=TrainConfig)
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    ablations: list[str] = field(default_factory=lambda: list(ABLATIONS))
    # seeds of the ablation trainings (Table 3); None = the same seeds as full KISA. Fewer seeds make
    # the ablation affordable on a CPU: it costs one training per ablation and seed.
    ablation_seeds: list[int] | None = None
    ft: FTConfig = field(default_factory=FTConfig)
    uvd: UVDConfig = field(default_factory=UVDConfig)
    kts: KTSConfig = field(default_factory=KTSConfig)
    max_plots: int = 4
    # also score the chain alignment to each test episode's task (when every task parses as a chain of
    # library skills joined by task_separator)
    task_aligned: bool = True
    task_separator: str = ", then "
    overwrite: bool = False
    # continue an interrupted run in output_dir: each KISA training that finished there with this run's
    # settings is loaded, not trained again (seeded, so the same weights); the rest is recomputed
    resume: bool = False


@dataclass
class MethodResult:
    name: str
    group: str  # "table1", "ablation" or "aligned"
    per_seed: list[dict[str, float]] = field(default_factory=list)  # mean over episodes, per seed
    per_episode: list[list[dict[str, float]]] = field(default_factory=list)
    note: str = ""
    # frames of each true skill by predicted skill (last column: unknown), summed over runs; None for
    # methods that name no skills
    confusion: np.ndarray | None = None

    def summary(self) -> dict[str, dict[str, float]]:
        return aggregate(self.per_seed) if self.per_seed else {}

    def add_run(self, preds, episodes, with_skills: bool, mirror_of: np.ndarray) -> None:
        """Score one run (a seed) of predictions on ``episodes``: per-episode rows, their mean, and the
        confusion counts when the method names skills."""
        rows = [
            prediction_metrics(p, e.truth, with_skills, mirror_of if with_skills else None)
            for p, e in zip(preds, episodes, strict=True)
        ]
        self.per_episode.append(rows)
        self.per_seed.append(_mean_row(rows))
        if with_skills:
            counts = sum(
                confusion_counts(p.frame_skills(), e.truth.skill_index, len(mirror_of))
                for p, e in zip(preds, episodes, strict=True)
            )
            self.confusion = counts if self.confusion is None else self.confusion + counts


def check_output_dir(out: Path, cfg: EvalConfig) -> None:
    """kisa-eval writes into an empty or new output_dir unless told to redo or continue the run there."""
    if out.exists() and any(out.iterdir()) and not (cfg.overwrite or cfg.resume):
        raise OutputExistsError(
            f"{out} already exists; choose another output_dir, pass --resume=true to continue that run "
            "or --overwrite=true to redo it."
        )


def _mean_row(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: v["mean"] for k, v in aggregate(rows).items()}


def _ablation_config(cfg: TrainConfig, name: str) -> TrainConfig:
    if name == "kisa":
        return cfg
    if name == "no_monotonic":
        return replace(cfg, loss=replace(cfg.loss, use_monotonic=False))
    if name == "paper_loss":
        return replace(cfg, loss=paper_loss(cfg.loss))
    if name == "no_history_negatives":
        if not (cfg.loss.use_history_negatives or cfg.loss.use_reversal_negatives):
            raise ConfigError(
                "Ablation 'no_history_negatives' needs a training with history negatives, and this one "
                "has none (kisa-train's default loss); compare with the paper's loss instead: "
                "--ablations='[paper_loss]'."
            )
        return replace(cfg, loss=replace(cfg.loss, use_history_negatives=False, use_reversal_negatives=False))
    if name == "no_temporal_module":
        return replace(cfg, temporal=False)
    raise ConfigError(f"Unknown ablation {name!r}; choose from {list(ABLATIONS)}.")


def run_evaluation(cfg: EvalConfig, vision_encoder=None, text_encoder=None) -> dict[str, Any]:
    """Train / run every method, score them on the test split, write tables and plots."""
    from kisa_lerobot.data import open_dataset, read_annotations, read_skill_library
    from kisa_lerobot.encoders.cache import EmbeddingCache
    from kisa_lerobot.pipeline.episodes import load_labelled_episodes, vision_only

    for a in cfg.ablations:
        _ablation_config(cfg.train, a)  # unknown names fail before any work
    if not cfg.seeds:
        raise ConfigError("seeds is empty; give at least one training seed, e.g. --seeds='[0,1,2]'.")
    if cfg.ablation_seeds is not None and cfg.ablations and not cfg.ablation_seeds:
        raise ConfigError("ablation_seeds is empty; give at least one seed, or ablations='[]' to skip them.")
    ablation_seeds = list(cfg.seeds if cfg.ablation_seeds is None else cfg.ablation_seeds)
    out = Path(cfg.output_dir)
    check_output_dir(out, cfg)
    preflight(cfg.train, cfg.test_root)
    out.mkdir(parents=True, exist_ok=True)
    tcfg = cfg.train
    if tcfg.torch_threads:
        torch.set_num_threads(tcfg.torch_threads)
    device = resolve_device(tcfg.device)
    if vision_encoder is None or text_encoder is None:
        v, t = build_encoders(tcfg, device)
        vision_encoder, text_encoder = vision_encoder or v, text_encoder or t

    data = prepare_training_data(tcfg, vision_encoder, text_encoder)
    test_ds = open_dataset(None, root=cfg.test_root)
    check_library(data.library, read_skill_library(test_ds.root))
    test_truth = read_annotations(test_ds, data.library)
    from kisa_lerobot.encoders.sampling import FrameSampling

    sampling = FrameSampling(stride=tcfg.stride, num_frames=tcfg.num_frames)
    cache = EmbeddingCache(tcfg.cache_dir) if tcfg.cache_dir else None
    test = load_labelled_episodes(
        test_ds,
        test_truth,
        vision_encoder,
        tcfg.camera_key,
        sampling,
        cache,
        None,
        tcfg.loop.progress,
        tcfg.state_keys,
    )
    if not test:
        raise NoAnnotationsError(f"No usable labelled episode in the test split {cfg.test_root}.")
    text = data.text_embeddings
    mirror_of = mirror_partners(data.library.names)
    orders = _chain_orders(test_ds, test, data.library, cfg.task_separator) if cfg.task_aligned else None

    results: dict[str, MethodResult] = {}
    if orders is not None:
        results["kisa_aligned"] = MethodResult("KISA aligned to the task's chain", "aligned")
    plot_payload = None
    variants = ["kisa", *cfg.ablations]
    for variant in variants:
        name = "KISA" if variant == "kisa" else f"KISA {ABLATION_LABELS[variant]}"
        res = results[variant] = MethodResult(name, "table1" if variant == "kisa" else "ablation")
        vcfg = _ablation_config(tcfg, variant)
        seeds = cfg.seeds if variant == "kisa" else ablation_seeds
        for seed in tqdm(seeds, desc=f"{variant} seeds", disable=not tcfg.loop.progress):
            trained = train_kisa_variant(
                vcfg, variant, int(seed), data, text, vision_encoder, text_encoder, out, device, cfg.resume
            )
            sims = similarity_curves(trained.module, test, text, device)
            preds = [
                to_native(segment_from_similarity(s, trained.checkpoint.peak), e.indices, e.length)
                for s, e in zip(sims, test, strict=True)
            ]
            res.add_run(preds, test, True, mirror_of)
            if variant == "kisa" and trained.checkpoint.has_refiner:
                refined = results.setdefault(
                    "kisa_refined", MethodResult("KISA + offline refiner (whole episode)", "table1")
                )
                fitted = FittedRefiner.from_checkpoint(trained.checkpoint, device)
                refined.add_run([fitted.segment(e) for e in test], test, True, mirror_of)
            if variant == "kisa" and orders is not None:
                prior, align = trained.checkpoint.chain_aligner()
                aligned_preds = [
                    to_native(align_chain(s, o, e.indices, prior, align), e.indices, e.length)
                    for s, o, e in zip(sims, orders, test, strict=True)
                ]
                results["kisa_aligned"].add_run(aligned_preds, test, True, mirror_of)
            if variant == "kisa" and plot_payload is None:
                plot_payload = (sims, preds, trained.checkpoint.peak)

    # FT-: per-frame MLP, vanilla frame-level contrastive alignment, peaks chosen on validation; it
    # reads the frame features only (the paper's FT-R3M / VIP / LIV), like UVD and KTS
    ft = results["ft"] = MethodResult("FT- (frame-level fine-tune)", "table1")
    ft_test = vision_only(test)
    for seed in tqdm(cfg.seeds, desc="FT- seeds", disable=not tcfg.loop.progress):
        aligner, peak = fit_ft_baseline(
            replace(cfg.ft, seed=int(seed)), tcfg, data, text, int(text_encoder.dim)
        )
        sims = similarity_curves(aligner.model, ft_test, text)
        preds = [
            to_native(segment_from_similarity(s, peak), e.indices, e.length)
            for s, e in zip(sims, test, strict=True)
        ]
        ft.add_run(preds, test, True, mirror_of)

    # UVD and KTS: unsupervised, deterministic, no skill names
    for key, label, fn in (
        ("uvd", "UVD", lambda e: uvd_segment(e.embeddings.numpy(), cfg.uvd)),
        ("kts", "KTS", lambda e: kts_segment(e.embeddings.numpy(), cfg.kts)),
    ):
        preds = [to_native(fn(e), e.indices, e.length) for e in test]
        results[key] = MethodResult(label, "table1", note="deterministic; names no skills")
        results[key].add_run(preds, test, False, mirror_of)

    if orders is not None:  # the durations alone: deterministic given the training split
        prior = DurationPrior.of_episodes(data.train, len(data.library))
        preds = [
            to_native(
                align_chain(None, o, e.indices, prior, ChainAlignConfig(), len(data.library)),
                e.indices,
                e.length,
            )
            for o, e in zip(orders, test, strict=True)
        ]
        results["instruction_only"] = MethodResult(
            "Instruction order + durations, no vision",
            "aligned",
            note="deterministic; segment lengths from the training split's per-skill durations",
        )
        results["instruction_only"].add_run(preds, test, True, mirror_of)

    # raw backbone similarity: only with an aligned image-text backbone
    aligned = tcfg.vision_encoder in ALIGNED_ENCODERS and tcfg.text_encoder == tcfg.vision_encoder
    one_camera = len(split_camera_key(tcfg.camera_key)) == 1
    raw = results["raw"] = MethodResult(f"Raw {tcfg.vision_encoder} similarity", "table1")
    if aligned and one_camera:
        val_sims = [_raw_sims(e, text) for e in data.val]
        peak, _ = select_peak_config(val_sims, data.val, tcfg.peak_search, tcfg.peak)
        preds = [
            to_native(raw_similarity_segment(e.embeddings, text, peak, aligned=True), e.indices, e.length)
            for e in test
        ]
        raw.add_run(preds, test, True, mirror_of)
    elif aligned:
        raw.note = f"n/a: raw similarity scores one camera's features; {tcfg.camera_key!r} names several"
    else:
        raw.note = (
            f"n/a: {tcfg.vision_encoder} + {tcfg.text_encoder} are not an aligned image-text backbone "
            "(configure clip or liv weights for both encoders)"
        )

    plots = _write_plots(out / "plots", test, plot_payload, data.library, cfg.max_plots)
    plots += _write_confusions(out / "confusion", results, data.library.names)
    meta = {
        "test_root": str(Path(cfg.test_root).resolve()),
        "test_episodes": len(test),
        "train_episodes": len(data.train),
        "val_episodes": len(data.val),
        "seeds": list(cfg.seeds),
        "ablation_seeds": ablation_seeds,
        "ablations": list(cfg.ablations),
        "camera_key": tcfg.camera_key,
        "state_keys": tcfg.state_keys,
        "vision_encoder": vision_encoder.name,
        "text_encoder": text_encoder.name,
        "sampling": sampling.id,
        "steps": tcfg.loop.steps,
    }
    write_tables(out, results, meta)
    (out / "results.json").write_text(
        json.dumps(
            {
                "meta": meta,
                "methods": {
                    k: {
                        "name": r.name,
                        "group": r.group,
                        "note": r.note,
                        "per_seed": r.per_seed,
                        "per_episode": r.per_episode,
                    }
                    for k, r in results.items()
                },
            },
            indent=1,
            default=_json_default,
        )
        + "\n",
        encoding="utf-8",
    )
    return {"output_dir": out, "results": results, "plots": plots, "meta": meta}


def train_kisa_variant(
    vcfg, variant: str, seed: int, data, text, vision_encoder, text_encoder, out: Path, device, resume=False
):
    """One seed of KISA (or an ablation variant) trained on the training episodes, its checkpoint
    under `out/checkpoints/<variant>_seed<seed>`. Shared by kisa-eval's Table 1 / 3 and the
    multi-split transfer table. KISA itself (``variant == "kisa"``) also fits the offline refiner
    when ``vcfg.refiner`` is enabled; the ablations never do. ``resume``: a training that finished
    there with the same settings is loaded instead (an unfinished one is trained again from the
    start, as early stopping keeps its best weights in memory only)."""
    template = make_template(
        vcfg, vision_encoder, text_encoder, data.library, {**data.info, "variant": variant}, data.state_stats
    )
    loop = replace(vcfg.loop, seed=seed)
    refiner = vcfg.refiner if variant == "kisa" and vcfg.refiner.enabled else None
    unlabelled = data.unlabelled if refiner is not None else []  # only the refiner self-trains
    ckpt_dir = out / "checkpoints" / f"{variant}_seed{seed}"
    if resume:
        done = load_finished(
            ckpt_dir, template, loop, len(data.train), len(data.val), device, refiner, len(unlabelled)
        )
        if done is not None:
            log.info("Reusing the finished training in %s", ckpt_dir)
            return done
        shutil.rmtree(ckpt_dir, ignore_errors=True)
    return train_kisa(
        data.train,
        data.val,
        text,
        template,
        loop,
        output_dir=ckpt_dir,
        device=device,
        peak_search=vcfg.peak_search,
        refiner=refiner,
        unlabelled=unlabelled,
        self_training=vcfg.self_training,
    )


def fit_ft_baseline(ft_cfg: FTConfig, tcfg: TrainConfig, data, text: torch.Tensor, text_dim: int):
    """FT- for one seed: the frame-level aligner fitted on the training episodes' frame features
    (vision only, like UVD and KTS) and its peak parameters chosen on the validation episodes, as
    KISA's are. Shared by kisa-eval's Table 1 and the multi-split transfer table."""
    from kisa_lerobot.pipeline.episodes import vision_only

    aligner = FrameAligner(int(data.train[0].embeddings.shape[1]), text_dim, ft_cfg)
    aligner.fit(
        [e.embeddings for e in data.train],
        [torch.from_numpy(e.sampled_skills) for e in data.train],
        text,
        progress=tcfg.loop.progress,
    )
    val = vision_only(data.val)
    peak, _ = select_peak_config(
        similarity_curves(aligner.model, val, text), val, tcfg.peak_search, tcfg.peak
    )
    return aligner, peak


def _chain_orders(test_ds, test, library, separator: str) -> list[list[int]] | None:
    """Per test episode, the skills its task names in order; None when any task is not such a chain."""
    from kisa_lerobot.data.dataset_io import episode_task

    try:
        return [
            parse_chain(episode_task(test_ds, e.episode_index), library.aliases(), separator) for e in test
        ]
    except ValueError as err:  # a clause that is no library skill, or several tasks in an episode
        log.warning("No task-aligned table: %s", err)
        return None


def _json_default(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    raise TypeError(type(x).__name__)


def _raw_sims(ep, text: torch.Tensor) -> np.ndarray:
    x = torch.nn.functional.normalize(ep.embeddings.float(), dim=-1)
    return (x @ torch.nn.functional.normalize(text.float(), dim=-1).T).double().numpy()


def _cell(summary: dict, key: str, scale: float, digits: int) -> str:
    s = summary.get(key)
    if s is None or not math.isfinite(s["mean"]):
        return "n/a"
    if s["n"] <= 1:
        return f"{s['mean'] * scale:.{digits}f}"
    return f"{s['mean'] * scale:.{digits}f} ± {s['std'] * scale:.{digits}f}"


def write_tables(out: Path, results: dict[str, MethodResult], meta: dict) -> None:
    """``table.md`` (Table 1 + Table 3) and ``table.csv``."""
    header = "| Method | " + " | ".join(m[1] for m in METRICS) + " | Runs |"
    sep = "|" + "---|" * (len(METRICS) + 2)

    def line(r: MethodResult) -> str:
        s = r.summary()
        if not r.per_seed:
            return f"| {r.name} | " + " | ".join("n/a" for _ in METRICS) + f" | {r.note} |"
        cells = [_cell(s, k, sc, d) for k, _, sc, d in METRICS]
        return f"| {r.name} | " + " | ".join(cells) + f" | {len(r.per_seed)} |"

    t1 = [results[k] for k in ("kisa", "kisa_refined", "ft", "uvd", "kts", "raw") if k in results]
    abl = [results["kisa"]] + [r for r in results.values() if r.group == "ablation"]
    aligned = [r for r in results.values() if r.group == "aligned"]
    lines = [
        "# KISA keyframe and skill annotation — evaluation",
        "",
        f"Test split `{meta['test_root']}`: {meta['test_episodes']} episodes; trained on {meta['train_episodes']} "
        f"episodes, peaks chosen on {meta['val_episodes']} validation episodes; seeds {meta['seeds']} "
        + (f"(ablations on seeds {meta['ablation_seeds']}); " if meta["ablations"] else "(no ablations); ")
        + f"{meta['steps']} steps; camera(s) `{meta['camera_key']}`"
        + (f" + robot state `{meta['state_keys']}` (KISA only)" if meta.get("state_keys") else "")
        + f"; encoders `{meta['vision_encoder']}` / "
        f"`{meta['text_encoder']}`; sampling `{meta['sampling']}`.",
        "Figures: mean over test episodes per run, then mean ± std over runs (seeds). @100 = the paper's "
        "protocol (videos resampled to 100 frames, ±2 frames, one-to-one matching); native = native frames "
        "with the same window scaled to the episode. Strict = interior keyframes only (the episode's last "
        "frame, which every method and every ground truth ends on, dropped from both lists), with the MAE "
        "over the pairs strict F1 matched; the unmarked F1 / MAE columns are the paper-compatible ones over "
        "all keyframes. UVD and KTS name no skills (top-1 n/a).",
        "",
        "## Table 1 — keyframe identification and skill annotation",
        "",
        header,
        sep,
        *[line(r) for r in t1],
        "",
        *(
            [
                "## Given each episode's chain of skills (`kisa-annotate --align_to_task`)",
                "",
                "The task names the segments and their order; only the boundaries are placed.",
                "",
                header,
                sep,
                *[line(r) for r in aligned],
                "",
            ]
            if aligned
            else []
        ),
        "## Table 3 — ablation (each a separate training configuration)",
        "",
        header,
        sep,
        *[
            line(r) if r is not results["kisa"] else line(replace(r, name=ABLATION_LABELS["kisa"]))
            for r in abl
        ],
        "",
    ]
    notes = [f"- {r.name}: {r.note}" for r in results.values() if r.note]
    if notes:
        lines += ["Notes:", "", *notes, ""]
    (out / "table.md").write_text("\n".join(lines), encoding="utf-8")
    with open(out / "table.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "id",
                "method",
                "group",
                "runs",
                *[f"{k}_{s}" for k, *_ in METRICS for s in ("mean", "std")],
                "note",
            ]
        )
        for key, r in results.items():
            s = r.summary()
            vals = []
            for k, *_ in METRICS:
                entry = s.get(k)
                ok = entry is not None and math.isfinite(entry["mean"])
                vals += [f"{entry['mean']:.6f}" if ok else "n/a", f"{entry['std']:.6f}" if ok else "n/a"]
            w.writerow([key, r.name, r.group, len(r.per_seed), *vals, r.note])


def _write_confusions(folder: Path, results: dict[str, MethodResult], names) -> list[Path]:
    """Per method that names skills: ``<id>.csv`` (frame counts, true skill by predicted skill, summed
    over its runs) and ``<id>.png`` (the same, each row normalised to the true skill's frames)."""
    from kisa_lerobot.pipeline.plots import plot_confusion

    paths = []
    for key, r in results.items():
        if r.confusion is None:
            continue
        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / f"{key}.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["true \\ predicted", *names, "unknown"])
            for name, row in zip(names, r.confusion, strict=True):
                w.writerow([name, *row.tolist()])
        runs = f"{len(r.per_seed)} run{'s' if len(r.per_seed) > 1 else ''}"
        paths.append(
            plot_confusion(
                folder / f"{key}.png",
                r.confusion,
                names,
                title=f"{r.name}: frames of each true skill by predicted skill (row-normalised, {runs})",
            )
        )
    return paths


def _write_plots(folder: Path, test, payload, library, max_plots: int) -> list[Path]:
    from kisa_lerobot.pipeline.plots import plot_confidence, plot_similarity

    if payload is None or max_plots <= 0:
        return []
    sims, preds, _ = payload
    paths = []
    for ep, sim, pred in list(zip(test, sims, preds, strict=True))[:max_plots]:
        tag = f"episode_{ep.episode_index:06d}"
        paths.append(
            plot_confidence(
                folder / f"{tag}_confidence.png",
                pred.frame_confidence,
                pred.keyframes,
                ep.truth.keyframes,
                pred.segment_skills,
                ep.truth.segments,
                library.names,
                title=f"Episode {ep.episode_index}: KISA confidence (red: predicted keyframes + skills, "
                "black dashed: ground truth)",
            )
        )
        kf_sampled = np.searchsorted(ep.indices, pred.keyframes)
        paths.append(
            plot_similarity(
                folder / f"{tag}_similarity.png",
                sim,
                library.names,
                ep.indices,
                ep.segments,
                kf_sampled,
                title=f"Episode {ep.episode_index}: skill-by-frame similarity (white: ground-truth segments, "
                "red ▼: predicted keyframes)",
            )
        )
    return paths

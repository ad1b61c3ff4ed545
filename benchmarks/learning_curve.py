"""Learning curve: KISA, its offline refiner, FT-, the supervised causal probe, UVD and KTS against the
number of labelled demos.

What caps library-wide annotation (no instruction): the frozen features, or the data and training
budget? Each method is trained on the first N labelled demos (N in ``--sizes``), each until its
validation score (mean of strict F1@100 and top-1) stops improving (``patience`` evaluations; the
best step is reported), and scored on ONE fixed test split from a disjoint seed stream, plus its
long chains (>= ``long_chain_min_tasks`` tasks). The probe (KISA's temporal module + a linear head,
cross-entropy on the true skill) is the ceiling of a CAUSAL model on these features: if it stays far
below the targets at the largest N, more data will not reach them with a causal annotator; the
refiner is the same supervision with the whole episode in view.

The demos of ``--train_roots`` are taken in order (root by root, episode by episode): with
``kisa-playtable-demos`` every root is its own seed stream and episode i of a stream is always the
same demo, so the size-N set is exactly the first N demos, a subset of every larger set.

The committed curve (``benchmarks/learning_curve/``; the splits' ``kisa-playtable-demos`` commands
are in docs/results.md); its ``kisa+state`` rows come from the same command with
``--methods='[kisa]' --train.state_keys=observation.state``. The 100 / 300 points:

    .venv/bin/python benchmarks/learning_curve.py --train_roots='[/work/data/s3/train300]' \\
        --val_root=/work/data/s3/val/test --test_root=/work/data/s3/test/test \\
        --sizes='[100,300]' --methods='[kisa,probe,ft]' --output_dir=benchmarks/learning_curve \\
        --train.cache_dir=/work/data/s3/cache --train.torch_threads=1 --train.loop.steps=1200 \\
        --train.loop.val_every=100 --train.loop.patience=3 --probe.steps=1500 --probe.patience=3

The 1000 point (the same splits regenerated from their seeds, ten 100-demo training chunks; a
3000-step cap that early stopping never reached):

    .venv/bin/python benchmarks/learning_curve.py \\
        --train_roots='[/work/data/s4/chunk_00/train,...,/work/data/s4/chunk_09/train]' \\
        --val_root=/work/data/s4/val/test --test_root=/work/data/s4/test/test \\
        --sizes='[100,300,1000]' --methods='[kisa,probe,ft]' --output_dir=benchmarks/learning_curve \\
        --train.cache_dir=/work/data/s4/cache --train.torch_threads=1 --train.loop.steps=3000 \\
        --train.loop.val_every=100 --train.loop.patience=3 --probe.steps=3000 --probe.patience=3

With ``--train.state_keys=observation.state`` KISA, the probe and the refiner also read the robot's
state (FT-, UVD and KTS stay vision only); those runs are written as ``<method>+state`` beside the
vision-only ones, so one output folder holds both curves.

The offline refiner (``refiner``: KISA's module with bidirectional attention, reading the whole
episode; ``kisa_lerobot.model.refiner``) and the unsupervised UVD / KTS (no training: the same figures
at every size) on the same splits, and the refiner's seeds 1 and 2 at 1000 demos (the 1400 point
adds chunks 10-13, seeds 2820-2823):

    .venv/bin/python benchmarks/learning_curve.py --train_roots='[<the ten chunks>]' \\
        --val_root=/work/data/s4/val/test --test_root=/work/data/s4/test/test \\
        --sizes='[100,300,1000]' --methods='[refiner]' --train.state_keys=observation.state \\
        --output_dir=benchmarks/learning_curve --train.cache_dir=/work/data/s4/cache --train.torch_threads=1
    .venv/bin/python benchmarks/learning_curve.py ... --methods='[uvd,kts,refiner]'     # vision only
    .venv/bin/python benchmarks/learning_curve.py ... --sizes='[1000]' --methods='[refiner]' \\
        --seeds='[1,2]' --train.state_keys=observation.state

Semi-supervised points (issue 32): ``--unlabeled_roots`` (datasets whose label columns are never
read) and ``--unlabeled_sizes`` give the refiner the first U of their episodes to self-train on
(``kisa_lerobot.pipeline.self_training``, ``--self_training.*``); those runs are named
``refiner[+state]+u<U>`` (the refiner's own confident labels) or ``+t<U>``
(``--self_training.source=task``) and drawn beside the labelled-only ones (U = 0). The 2026-12-24
curve (``docs/figures/semi_supervised_curve.*``; docs/results.md has the splits' commands and the
flags of each point):

    .venv/bin/python benchmarks/learning_curve.py --train_roots='[/work/data/s5/chunk_00/train,/work/data/s5/chunk_01/train,/work/data/s5/chunk_02/train]' \\
        --unlabeled_roots='[/work/data/s5/chunk_03/train,...,/work/data/s5/chunk_07/train]' \\
        --val_root=/work/data/s5/val/test --test_root=/work/data/s5/test/test --methods='[refiner]' \\
        --sizes='[25,100]' --unlabeled_sizes='[0,500]' --self_training.source=task \\
        --train.state_keys=observation.state --output_dir=/work/data/s5/semi \\
        --train.cache_dir=/work/data/s5/cache --train.torch_threads=1

Resumable: each (method, size, seed) writes ``runs/<method>[+state]_n<N>_s<seed>.json`` when done and
is skipped on a rerun; ``learning_curve.csv`` and ``learning_curve.png`` are rewritten from all runs.
"""

from __future__ import annotations

import csv
import json
import math
import re
import resource
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from kisa_lerobot.baselines.ft import FrameAligner, FTConfig
from kisa_lerobot.baselines.kts import KTSConfig, kts_segment
from kisa_lerobot.baselines.probe import ProbeConfig, SkillProbe
from kisa_lerobot.baselines.uvd import UVDConfig, uvd_segment
from kisa_lerobot.encoders.augment import AugmentConfig
from kisa_lerobot.metrics import aggregate, mirror_partners, selection_score
from kisa_lerobot.model.refiner import RefinerConfig
from kisa_lerobot.pipeline.predict import (
    prediction_metrics,
    segment_from_similarity,
    select_peak_config,
    similarity_curves,
    to_native,
)
from kisa_lerobot.pipeline.refinement import fit_refiner
from kisa_lerobot.pipeline.self_training import SelfTrainingConfig, self_train_refiner, task_aligned_labels
from kisa_lerobot.pipeline.training import LoopConfig, TrainConfig

METHODS = ("kisa", "ft", "probe", "refiner", "uvd", "kts")
LABELS = {
    "kisa": "KISA",
    "ft": "FT-",
    "probe": "supervised causal probe (a causal model's ceiling on these features)",
    "refiner": "KISA's offline refiner (whole episode)",
    "uvd": "UVD (unsupervised, names no skills)",
    "kts": "KTS (unsupervised, names no skills)",
}
UNSUPERVISED = ("uvd", "kts")  # no training: the same figures at every size, no top-1
STATE_SUFFIX = "+state"  # runs whose KISA / probe also read the robot state (--train.state_keys)
# refiner runs self-trained on that many unlabelled demos: refiner+state+u500 (its own confident
# labels), refiner+state+t500 (task-listing episodes labelled by KISA aligned to the task)
UNLABELLED_TAGS = {"refiner": "u", "task": "t"}
# ... and refiner+state+aug1: trained with one augmented view of every labelled demo (--train.augment)
RUN_NAME = re.compile(
    r"^(?P<base>[a-z]+)(?P<state>\+state)?(?:\+aug(?P<aug>\d+))?(?:\+(?P<tag>[ut])(?P<u>\d+))?$"
)
REPORTED = ("strict_f1_100", "f1_100", "strict_mae_100", "mae_100", "number_error", "top1", "mirror_error")


def _default_train() -> TrainConfig:
    """kisa-train's defaults (the best measured library-wide settings), vision only and without
    augmented views: the curve's ``+state`` runs add ``--train.state_keys=observation.state``, its
    ``+aug1`` runs ``--train.augment.views=1``; no intermediate checkpoints."""
    return TrainConfig(state_keys=None, augment=AugmentConfig(views=0), loop=LoopConfig(save_every=10**9))


@dataclass
class CurveConfig:
    train_roots: list[str] = field(default_factory=list)
    val_root: str = ""
    test_root: str = ""
    sizes: list[int] = field(default_factory=lambda: [100, 300, 1000, 2000])
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    seeds: list[int] = field(default_factory=lambda: [0])
    output_dir: str = "benchmarks/learning_curve"
    long_chain_min_tasks: int = 8
    train: TrainConfig = field(default_factory=_default_train)
    ft: FTConfig = field(default_factory=lambda: FTConfig(width=128, lr=1e-3, steps=4000))
    ft_every: int = 200
    ft_patience: int = 5
    probe: ProbeConfig = field(default_factory=ProbeConfig)
    refiner: RefinerConfig = field(default_factory=RefinerConfig)
    # unlabelled demos for the refiner's self-training (their label columns are never read); 0 = none
    unlabeled_roots: list[str] = field(default_factory=list)
    unlabeled_sizes: list[int] = field(default_factory=lambda: [0])
    self_training: SelfTrainingConfig = field(default_factory=SelfTrainingConfig)


def split_name(name: str) -> tuple[str, bool, int, str | None]:
    """(method, reads the state, unlabelled demos, their label source) of a run name such as
    ``refiner+state+u500``."""
    m = RUN_NAME.match(name)
    if m is None:
        raise ValueError(f"{name!r} is not a learning-curve run name")
    source = {v: k for k, v in UNLABELLED_TAGS.items()}.get(m["tag"])
    return m["base"], bool(m["state"]), int(m["u"] or 0), source


def augmented_views(name: str) -> int:
    """Augmented views of every labelled demo a run trained with (``+aug<V>``; 0 = none)."""
    m = RUN_NAME.match(name)
    if m is None:
        raise ValueError(f"{name!r} is not a learning-curve run name")
    return int(m["aug"] or 0)


def _rows(preds, episodes, mirror_of, with_skills=True) -> list[dict]:
    return [
        prediction_metrics(p, e.truth, with_skills, mirror_of) for p, e in zip(preds, episodes, strict=True)
    ]


def _means(rows) -> dict[str, float]:
    return {k: v["mean"] for k, v in aggregate(rows).items()}


def _score(rows) -> float:
    return selection_score(_means(rows))


def load_split(root: str, cfg: TrainConfig, vision, library, limit: int | None = None, augmentation=None):
    from kisa_lerobot.data import open_dataset, read_annotations
    from kisa_lerobot.encoders.cache import EmbeddingCache
    from kisa_lerobot.encoders.sampling import FrameSampling
    from kisa_lerobot.pipeline.episodes import load_labelled_episodes

    ds = open_dataset(None, root=root)
    truth = read_annotations(ds, library)
    ids = sorted(truth)[:limit] if limit is not None else sorted(truth)
    sampling = FrameSampling(stride=cfg.stride, num_frames=cfg.num_frames)
    cache = EmbeddingCache(cfg.cache_dir) if cfg.cache_dir else None
    eps = load_labelled_episodes(
        ds,
        truth,
        vision,
        cfg.camera_key,
        sampling,
        cache,
        ids,
        cfg.loop.progress,
        cfg.state_keys,
        augmentation,
    )
    tasks = {e["episode_index"]: len(e["tasks"]) for e in _playtable_meta(ds.root)}
    return ds, eps, tasks


def _playtable_meta(root) -> list[dict]:
    path = Path(root) / "meta" / "playtable_episodes.json"
    return json.loads(path.read_text()) if path.is_file() else []


def run_method(
    method,
    train,
    val,
    test,
    long_ids,
    text,
    library,
    cfg: CurveConfig,
    seed,
    state_stats,
    vision,
    tenc,
    unlabelled=(),
):
    """Train one method on ``train`` with early stopping on ``val`` (the refiner also self-trains on
    ``unlabelled`` episodes when given); test-split figures."""
    from kisa_lerobot.pipeline.episodes import vision_only
    from kisa_lerobot.pipeline.training import make_template, train_kisa

    mirror_of = mirror_partners(library.names)
    default_peak = cfg.train.peak
    info: dict = {}
    if method == "kisa":
        template = make_template(cfg.train, vision, tenc, library, {"learning_curve": True}, state_stats)
        loop = replace(cfg.train.loop, seed=int(seed))
        res = train_kisa(train, val, text, template, loop, peak_search=cfg.train.peak_search)
        stop = res.checkpoint.train.get("early_stopping", {})
        info = {"best_step": stop.get("best_step", res.step), "stopped_at": stop.get("stopped_at", res.step)}
        sims = similarity_curves(res.module, test, text)
        preds = [
            to_native(segment_from_similarity(s, res.checkpoint.peak), e.indices, e.length)
            for s, e in zip(sims, test, strict=True)
        ]
    elif method == "ft":
        tr, va, te = vision_only(train), vision_only(val), vision_only(test)
        aligner = FrameAligner(
            int(tr[0].embeddings.shape[1]), int(text.shape[1]), replace(cfg.ft, seed=int(seed))
        )

        def evaluate() -> float:
            sims = similarity_curves(aligner.model, va, text)
            return _score(
                _rows(
                    [
                        to_native(segment_from_similarity(s, default_peak), e.indices, e.length)
                        for s, e in zip(sims, va, strict=True)
                    ],
                    va,
                    mirror_of,
                )
            )

        aligner.fit(
            [e.embeddings for e in tr],
            [torch.from_numpy(e.sampled_skills) for e in tr],
            text,
            progress=cfg.train.loop.progress,
            evaluate=evaluate,
            every=cfg.ft_every,
            patience=cfg.ft_patience,
        )
        peak, _ = select_peak_config(
            similarity_curves(aligner.model, va, text), va, cfg.train.peak_search, default_peak
        )
        info = {"best_step": aligner.best_step}
        sims = similarity_curves(aligner.model, te, text)
        preds = [
            to_native(segment_from_similarity(s, peak), e.indices, e.length)
            for s, e in zip(sims, te, strict=True)
        ]
    elif method == "probe":
        state_dim = 0 if state_stats is None else len(state_stats["mean"])
        dim = int(train[0].inputs.shape[1]) - state_dim
        probe = SkillProbe(dim, len(library), replace(cfg.probe, seed=int(seed)), state_dim=state_dim)
        if state_dim:
            probe.model.set_state_stats(torch.tensor(state_stats["mean"]), torch.tensor(state_stats["std"]))

        def score(preds, eps) -> float:
            return _score(
                _rows(
                    [to_native(p, e.indices, e.length) for p, e in zip(preds, eps, strict=True)],
                    eps,
                    mirror_of,
                )
            )

        probe.fit(
            train,
            evaluate=lambda: score([probe.predict(e, 2) for e in val], val),
            progress=cfg.train.loop.progress,
        )
        info = {"best_step": probe.best_step, "min_run": probe.select_min_run(val, score)}
        preds = [to_native(probe.predict(e), e.indices, e.length) for e in test]
    elif method in UNSUPERVISED:
        segment = (
            (lambda e: uvd_segment(e.embeddings.numpy(), UVDConfig()))
            if method == "uvd"
            else (lambda e: kts_segment(e.embeddings.numpy(), KTSConfig()))
        )
        preds = [to_native(segment(e), e.indices, e.length) for e in test]
        info = {"best_step": 0}
    elif method == "refiner":
        rcfg, progress = replace(cfg.refiner, seed=int(seed)), cfg.train.loop.progress
        if unlabelled:
            given = []
            if cfg.self_training.source == "task":  # KISA on the same labels, aligned to each task
                template = make_template(
                    cfg.train, vision, tenc, library, {"learning_curve": True}, state_stats
                )
                res = train_kisa(train, val, text, template, replace(cfg.train.loop, seed=int(seed)))
                sep = cfg.self_training.task_separator
                given = task_aligned_labels(res.module, text, res.checkpoint, list(unlabelled), sep)
            fitted = self_train_refiner(
                train,
                val,
                list(unlabelled),
                len(library),
                rcfg,
                cfg.self_training,
                state_stats,
                progress,
                given,
            )
        else:
            fitted = fit_refiner(train, val, len(library), rcfg, state_stats, progress)
        info = {
            "best_step": fitted.info["best_step"],
            "rule": fitted.rule.to_dict(),
            "refiner": cfg.refiner.to_dict(),
            **({"self_training": fitted.info["self_training"]} if unlabelled else {}),
        }
        preds = [fitted.segment(e) for e in test]
    else:
        raise ValueError(f"Unknown method {method!r}; choose from {list(METHODS)}.")
    rows = _rows(preds, test, mirror_of, with_skills=method not in UNSUPERVISED)
    long_rows = [r for r, e in zip(rows, test, strict=True) if e.episode_index in long_ids]
    return {"test": _means(rows), "test_long": _means(long_rows) if long_rows else {}, **info}


def run_curve(cfg: CurveConfig, vision=None, text_encoder=None) -> Path:
    from kisa_lerobot.data import open_dataset, read_skill_library
    from kisa_lerobot.data.state import state_statistics
    from kisa_lerobot.pipeline.training import build_encoders, resolve_device

    for m in cfg.methods:
        if m not in METHODS:
            raise ValueError(f"Unknown method {m!r}; choose from {list(METHODS)}.")
    if not cfg.train_roots or not cfg.val_root or not cfg.test_root:
        raise ValueError(
            "Give --train_roots, --val_root and --test_root (labelled datasets, e.g. Playtable demos)."
        )
    out = Path(cfg.output_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    if cfg.train.torch_threads:
        torch.set_num_threads(cfg.train.torch_threads)
    if vision is None or text_encoder is None:
        vision, text_encoder = build_encoders(cfg.train, resolve_device("cpu"))
    library = read_skill_library(open_dataset(None, root=cfg.train_roots[0]).root)
    text = text_encoder.encode_texts(list(library.texts))
    state_stats = None
    if cfg.train.state_keys:
        mean, std = state_statistics(open_dataset(None, root=cfg.train_roots[0]), cfg.train.state_keys)
        state_stats = {"mean": mean.tolist(), "std": std.tolist()}

    need = max(cfg.sizes)
    views = cfg.train.augment.views  # augmented views (kisa-train --augment): the refiner method uses them
    train_all, views_all = [], [[] for _ in range(views)]
    for root in cfg.train_roots:
        if len(train_all) >= need:
            break
        limit = need - len(train_all)
        train_all += load_split(root, cfg.train, vision, library, limit)[1]
        if "refiner" in cfg.methods:
            for v in range(views):
                views_all[v] += load_split(
                    root, cfg.train, vision, library, limit, cfg.train.augment.view(v)
                )[1]
    _, val, _ = load_split(cfg.val_root, cfg.train, vision, library)
    _, test, tasks = load_split(cfg.test_root, cfg.train, vision, library)
    long_ids = {e for e, n in tasks.items() if n >= cfg.long_chain_min_tasks}
    pool = load_unlabelled(cfg, vision, max(cfg.unlabeled_sizes, default=0))

    for n in sorted(cfg.sizes):
        if n > len(train_all):
            print(f"size {n}: only {len(train_all)} labelled training demos available; skipped", flush=True)
            continue
        runs = [(m, u) for m in cfg.methods for u in sorted(cfg.unlabeled_sizes) if u == 0 or m == "refiner"]
        for method, u in runs:
            if u > len(pool):
                print(f"{u} unlabelled demos: only {len(pool)} available; skipped", flush=True)
                continue
            for seed in cfg.seeds:
                reads_state = cfg.train.state_keys and method not in ("ft", *UNSUPERVISED)
                tag = f"+{UNLABELLED_TAGS[cfg.self_training.source]}{u}" if u else ""
                aug = views if method == "refiner" else 0
                name = method + (STATE_SUFFIX if reads_state else "") + (f"+aug{aug}" if aug else "") + tag
                path = out / "runs" / f"{name}_n{n}_s{seed}.json"
                if path.is_file():
                    continue
                c0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
                labelled = train_all[:n] + [e for v in views_all[:aug] for e in v[:n]]
                result = run_method(
                    method,
                    labelled,
                    val,
                    test,
                    long_ids,
                    text,
                    library,
                    cfg,
                    seed,
                    state_stats,
                    vision,
                    text_encoder,
                    pool[:u],
                )
                c1 = resource.getrusage(resource.RUSAGE_SELF)
                result.update(
                    method=name,
                    size=n,
                    unlabelled=u,
                    seed=int(seed),
                    val_episodes=len(val),
                    test_episodes=len(test),
                    long_test_episodes=len(long_ids),
                    augmented_views=aug,
                    wall_s=time.perf_counter() - w0,
                    cpu_s=(c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime),
                    state_keys=cfg.train.state_keys,
                )
                tmp = path.with_suffix(".tmp")
                tmp.write_text(json.dumps(_finite(result), indent=1) + "\n")
                tmp.replace(path)
                t = result["test"]
                print(
                    f"{name} n={n} seed={seed}: strict F1@100 {t['strict_f1_100']:.3f}, F1@100 {t['f1_100']:.3f}, "
                    f"top-1 {t.get('top1', math.nan):.3f}, best step {result['best_step']}, "
                    f"{result['wall_s']:.0f} s",
                    flush=True,
                )
    write_outputs(out)
    return out


def load_unlabelled(cfg: CurveConfig, vision, need: int) -> list:
    """The first ``need`` episodes of ``cfg.unlabeled_roots``, root by root: frame embeddings and
    state only (``load_unlabelled_episodes`` never reads a label column)."""
    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.encoders.cache import EmbeddingCache
    from kisa_lerobot.encoders.sampling import FrameSampling
    from kisa_lerobot.pipeline.self_training import load_unlabelled_episodes

    tcfg, pool = cfg.train, []
    sampling = FrameSampling(stride=tcfg.stride, num_frames=tcfg.num_frames)
    cache = EmbeddingCache(tcfg.cache_dir) if tcfg.cache_dir else None
    for root in cfg.unlabeled_roots:
        if len(pool) >= need:
            break
        ds = open_dataset(None, root=root)
        wanted = list(range(min(int(ds.meta.total_episodes), need - len(pool))))
        pool += load_unlabelled_episodes(
            ds, vision, tcfg.camera_key, sampling, cache, tcfg.loop.progress, tcfg.state_keys, wanted
        )
    return pool


def _finite(x):
    """``x`` with every non-finite float (a MAE without a matched pair) as None, for strict JSON."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_outputs(out: Path) -> tuple[Path, Path]:
    """``learning_curve.csv`` (one row per method, size and seed, plus mean and std over seeds) and
    ``learning_curve.png`` (strict F1@100 and top-1 against the number of demos) from ``runs/``."""
    runs = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]
    csv_path, png_path = out / "learning_curve.csv", out / "learning_curve.png"
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "method",
                "size",
                "unlabelled",
                "seed",
                "best_step",
                *REPORTED,
                *[f"long_{k}" for k in REPORTED],
                "wall_s",
                "cpu_s",
            ]
        )
        for r in sorted(runs, key=lambda r: (r["method"], r["size"], r["seed"])):
            w.writerow(
                [
                    r["method"],
                    r["size"],
                    r.get("unlabelled", 0),
                    r["seed"],
                    r["best_step"],
                    *[_fmt(r["test"].get(k)) for k in REPORTED],
                    *[_fmt(r["test_long"].get(k)) for k in REPORTED],
                    f"{r['wall_s']:.0f}",
                    f"{r['cpu_s']:.0f}",
                ]
            )
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    extras = sorted(
        {(*split_name(r["method"])[2:], augmented_views(r["method"])) for r in runs} - {(0, None, 0)}
    )
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2), dpi=110)
    for ax, key, target, title in (
        (axes[0], "strict_f1_100", 0.90, "strict F1 @100"),
        (axes[1], "top1", 0.97, "top-1"),
    ):
        for method in sorted({r["method"] for r in runs}, key=_curve_order):
            pts = {}
            for r in runs:
                if r["method"] == method and r["test"].get(key) is not None:
                    pts.setdefault(r["size"], []).append(r["test"][key])
            if not pts:
                continue
            xs = sorted(pts)
            ys = np.array([np.mean(pts[x]) for x in xs])
            es = np.array([np.std(pts[x]) for x in xs])
            base, state, u, source = split_name(method)
            aug = augmented_views(method)
            label = (
                LABELS[base]
                + (" + robot state" if state else "")
                + (f" + {aug} augmented views" if aug else "")
            )
            how = "self-training" if source == "refiner" else "task-aligned labels + self-training"
            label += f" + {u} unlabelled ({how})" if u else ""
            extra = (u, source, aug)
            ax.errorbar(
                xs,
                100 * ys,
                yerr=100 * es,
                marker="s" if u else ("^" if aug else "o"),
                capsize=3,
                label=label,
                ls="--" if state else "-",
                # a method and its + state run share a colour; each unlabelled size / augmentation its own
                color=f"C{METHODS.index(base) if extra not in extras else len(METHODS) + extras.index(extra)}",
            )
        ax.axhline(100 * target, color="gray", ls="--", lw=1, label=f"target {100 * target:.0f} %")
        ax.set_xscale("log")
        sizes = sorted({r["size"] for r in runs})
        ax.set_xticks(sizes, [str(n) for n in sizes])  # the measured sizes, not powers of ten
        ax.minorticks_off()
        ax.set_xlabel("labelled training demos")
        ax.set_ylabel(f"{title} on the test split (%)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.set_title(title)
    handles, labels = axes[0].get_legend_handles_labels()  # every method has a strict F1
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=2, frameon=False)
    fig.suptitle("Library-wide annotation (no instruction) vs number of labelled Playtable demos")
    rows = (len(handles) + 1) // 2
    fig.set_figheight(5.2 + 0.22 * rows)
    fig.tight_layout(rect=(0, 0.045 * rows + 0.02, 1, 1))
    fig.savefig(png_path)
    plt.close(fig)
    return csv_path, png_path


def _curve_order(method: str) -> tuple[int, bool, int, str]:
    base, state, u, source = split_name(method)
    return METHODS.index(base), state, u, source or ""


def _fmt(v) -> str:
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4f}"


def parse_config(args: list[str]) -> CurveConfig:
    """``CurveConfig`` from ``--group.field=value`` flags over the curve's own defaults
    (``kisa_lerobot.cli.parse_config``: a nested flag keeps the group's other defaults)."""
    from kisa_lerobot.cli import parse_config as parse

    return parse(CurveConfig, args, "learning_curve")


def main() -> None:
    cfg = parse_config(sys.argv[1:])
    print(asdict(cfg)["sizes"], flush=True)
    print(f"wrote {run_curve(cfg)}", flush=True)


if __name__ == "__main__":
    main()

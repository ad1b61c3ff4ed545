"""The KISA training loop: cached embeddings in, a safetensors checkpoint out.

``train_kisa`` works on ``LabelledEpisode`` lists (embeddings already computed), so evaluation can
train several seeds and ablations on the same embeddings; ``run_training`` is the command's job:
open the dataset(s), read the ground truth, embed through the cache, encode the skill texts once,
train, choose the peak parameters on the validation split and save.

Each step draws ``batch_size`` whole episodes (as padded sequences) without replacement from a seeded
generator and applies ``kisa_loss``; AdamW with the paper's lr 1e-4 and weight decay 2e-5. Every
``val_every`` steps the validation loss (fixed anchors, eval mode) and the validation F1 are logged.
Resuming restores weights, AdamW moments, both RNG states and the step count.
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from kisa_lerobot.cli import ConfigError, OutputExistsError
from kisa_lerobot.data.ground_truth import NoAnnotationsError
from kisa_lerobot.encoders.augment import AugmentConfig
from kisa_lerobot.metrics import aggregate, selection_score
from kisa_lerobot.model.batch import EpisodeBatch, episode_batch
from kisa_lerobot.model.chain_alignment import DurationPrior
from kisa_lerobot.model.inference import PeakConfig, segment_from_similarity
from kisa_lerobot.model.losses import LossConfig, kisa_loss, library_wide_loss
from kisa_lerobot.model.lr_schedule import LR_SCHEDULES, lr_factor
from kisa_lerobot.model.refiner import RefinerConfig
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule
from kisa_lerobot.pipeline.checkpoint import (
    CONFIG_FILE,
    CheckpointMismatchError,
    EncoderSpec,
    KisaCheckpoint,
    check_library,
    load_checkpoint,
    save_checkpoint,
)
from kisa_lerobot.pipeline.data_parallel import DataParallel, main_first
from kisa_lerobot.pipeline.episodes import LabelledEpisode
from kisa_lerobot.pipeline.label_mapping import LabelMappingConfig, describe, map_subtask_texts
from kisa_lerobot.pipeline.predict import (
    ChainSearchConfig,
    PeakSearchConfig,
    prediction_metrics,
    select_chain_alignment,
    select_peak_config,
    similarity_curves,
    to_native,
)
from kisa_lerobot.pipeline.refinement import FittedRefiner, fit_refiner
from kisa_lerobot.pipeline.self_training import (
    SelfTrainingConfig,
    UnlabelledEpisode,
    self_train_refiner,
    task_aligned_labels,
)

log = logging.getLogger(__name__)
VAL_SEED = 12345  # anchors / negatives of the validation loss: the same at every evaluation


def resolve_device(device: str) -> torch.device:
    """``"auto"`` = CUDA when present, else CPU; anything else is passed to ``torch.device``."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


@dataclass
class LoopConfig:
    """Optimisation settings of ``train_kisa``: the best measured library-wide settings
    (docs/results.md, issue 18), trained until the validation score stops improving. The paper's:
    ``--loop.steps=2000 --loop.batch_size=32 --loop.lr=1e-4 --loop.patience=0``."""

    steps: int = 4000  # an upper bound: early stopping (patience) ends most runs before it
    batch_size: int = 16
    lr: float = 1e-3
    # "constant" (paper) or "cosine": decay to 0 over ``steps`` (for short CPU runs)
    lr_schedule: str = "constant"
    weight_decay: float = 2e-5
    seed: int = 0
    val_every: int = 100
    save_every: int = 500
    grad_clip: float = 1.0
    progress: bool = True
    # early stopping: stop once the validation score (mean of strict F1@100 and top-1 at the default
    # peaks, measured every val_every steps) has not improved for this many evaluations, and keep the
    # best evaluated weights; 0 = train all ``steps``
    patience: int = 5


def validation_score(entry: dict[str, float]) -> float:
    """The early-stopping score of a validation entry: mean of strict F1@100 and top-1."""
    return selection_score(entry, "val_")


@dataclass
class TrainResult:
    module: TemporalModule
    checkpoint: KisaCheckpoint
    history: list[dict[str, Any]]
    step: int
    main: bool = True  # False on the other processes of a data-parallel run (no checkpoint there)


def _batch(episodes: list[LabelledEpisode], picks: list[int], device) -> EpisodeBatch:
    return episode_batch([episodes[i] for i in picks]).to(device)


@torch.no_grad()
def evaluate_loss(
    module, episodes: list[LabelledEpisode], text: torch.Tensor, loss_cfg: LossConfig, batch_size: int, device
) -> float:
    """Mean KISA loss over ``episodes`` in eval mode with fixed sampling (comparable across steps)."""
    was = module.training
    module.eval()
    g = torch.Generator().manual_seed(VAL_SEED)
    total, count = 0.0, 0
    for start in range(0, len(episodes), batch_size):
        picks = list(range(start, min(start + batch_size, len(episodes))))
        out = kisa_loss(module, _batch(episodes, picks, device), text.to(device), loss_cfg, g)
        total += float(out["loss"]) * len(picks)
        count += len(picks)
    module.train(was)
    return total / max(count, 1)


def validation_scores(module, episodes, text, peak: PeakConfig, device) -> dict[str, float]:
    """Mean strict and paper-compatible F1 (100-frame protocol), number error and top-1 of ``module``
    on ``episodes``."""
    sims = similarity_curves(module, episodes, text, device)
    rows = [
        prediction_metrics(to_native(segment_from_similarity(s, peak), e.indices, e.length), e.truth, True)
        for s, e in zip(sims, episodes, strict=True)
    ]
    stats = aggregate(rows)
    return {k: stats[k]["mean"] for k in ("strict_f1_100", "f1_100", "number_error", "top1")}


def train_kisa(
    train_eps: list[LabelledEpisode],
    val_eps: list[LabelledEpisode],
    text_embeddings: torch.Tensor,
    template: KisaCheckpoint,
    loop: LoopConfig,
    output_dir: str | Path | None = None,
    resume: bool = False,
    device: str | torch.device = "cpu",
    peak_search: PeakSearchConfig | None = None,
    parallel: DataParallel | None = None,
    refiner: RefinerConfig | None = None,
    unlabelled: list[UnlabelledEpisode] | None = None,
    self_training: SelfTrainingConfig | None = None,
) -> TrainResult:
    """Train a temporal module (sizes, loss, encoders, library from ``template``); save to
    ``output_dir`` every ``save_every`` steps and at the end (with the peak parameters chosen on
    ``val_eps``, and with ``refiner`` enabled the offline refiner trained on the same episodes, then
    self-trained on ``unlabelled`` ones when given; see ``kisa_lerobot.pipeline.self_training``).
    ``resume=True`` continues from the checkpoint in ``output_dir``. ``parallel``: the process group
    of an ``accelerate launch`` run (see ``kisa_lerobot.pipeline.data_parallel``)."""
    if not train_eps:
        raise NoAnnotationsError("No training episodes: every episode was unlabelled or too short.")
    if loop.lr_schedule not in LR_SCHEDULES:
        raise ConfigError(f"--loop.lr_schedule={loop.lr_schedule!r} is not one of {LR_SCHEDULES}.")
    if not val_eps:
        raise ConfigError(
            "No validation episodes: peak parameters are chosen on a held-out split; give val_root or a "
            "val_fraction that leaves at least one labelled episode."
        )
    if unlabelled and not (refiner is not None and refiner.enabled):
        raise ConfigError(
            "--unlabeled_root trains the offline refiner on unlabelled episodes; it needs "
            "--refiner.enabled=true (the default)."
        )
    if text_embeddings.shape[0] != len(template.library):
        raise ValueError(
            f"{text_embeddings.shape[0]} text embeddings for a library of {len(template.library)} skills."
        )
    device = torch.device(device)
    torch.manual_seed(loop.seed)
    module = TemporalModule(template.temporal)
    if template.temporal.state_dim:
        module.set_state_stats(
            torch.tensor(template.state_stats["mean"]), torch.tensor(template.state_stats["std"])
        )
    module = module.to(device)
    opt = torch.optim.AdamW(module.parameters(), lr=loop.lr, weight_decay=loop.weight_decay)
    gen = torch.Generator().manual_seed(loop.seed)
    step = 0
    history: list[dict[str, Any]] = []
    out_dir = Path(output_dir) if output_dir is not None else None
    if resume:
        if out_dir is None or not (out_dir / CONFIG_FILE).is_file():
            raise ConfigError(f"resume=true but {out_dir} holds no checkpoint; run without resume first.")
        prev = load_checkpoint(out_dir, with_optimizer=True)
        _check_resumable(prev, template)
        module.load_state_dict(prev.state_dict)
        opt.load_state_dict(prev.optimizer_state)
        torch.set_rng_state(prev.rng_state["rng.torch"])
        if "rng.generator" in prev.rng_state:
            gen.set_state(prev.rng_state["rng.generator"])
        step = prev.step
        history = list(prev.train.get("history", []))
        log.info("Resuming from step %d of %s", step, out_dir)
    main = parallel is None or parallel.is_main
    if parallel is not None:
        if len(train_eps) < parallel.world_size:
            raise ConfigError(
                f"{len(train_eps)} training episode(s) for {parallel.world_size} processes; every process "
                "needs at least one: launch fewer processes or give more episodes."
            )
        parallel.broadcast_parameters(module)

    text = text_embeddings.float()
    train_info = {
        **asdict(loop),
        "train_episodes": len(train_eps),
        "val_episodes": len(val_eps),
        "device": str(device),
        **template.train,
    }
    if parallel is not None:
        train_info["num_processes"] = parallel.world_size
    if unlabelled:
        train_info["unlabelled_episodes"] = len(unlabelled)

    def snapshot(at_step: int, final: bool) -> KisaCheckpoint:
        ckpt = replace(template, step=at_step, train={**train_info, "history": history})
        ckpt.text_embeddings = text
        if final:
            sims = similarity_curves(module, val_eps, text, device)
            ckpt.peak, ckpt.peak_selection = select_peak_config(
                sims, val_eps, peak_search or PeakSearchConfig(), template.peak
            )
            prior = DurationPrior.of_episodes(train_eps, len(template.library))
            align, align_summary = select_chain_alignment(sims, val_eps, prior, ChainSearchConfig())
            ckpt.chain_alignment = {
                "config": align.to_dict(),
                "durations": asdict(prior),
                "selection": align_summary,
            }
            module.train()
        return ckpt

    module.train()
    bar = tqdm(
        total=loop.steps, initial=step, desc="kisa-train", unit="step", disable=not (loop.progress and main)
    )
    last_loss = math.nan
    scored = [e for e in history if "val_strict_f1_100" in e]  # a resumed run's earlier evaluations
    best = max(scored, key=validation_score) if scored else None
    best_weights = None  # of the best evaluation, when early stopping
    while step < loop.steps:
        stop = (
            bool(loop.patience)
            and best is not None
            and (step - best["step"]) >= loop.patience * loop.val_every
        )
        if parallel is not None and loop.patience:  # only the main process validates: it decides for all
            stop = parallel.main_decides(stop)
        if stop:
            if main:
                log.info(
                    "Early stop at step %d: no better validation score since step %d", step, best["step"]
                )
            break
        for group in opt.param_groups:
            group["lr"] = loop.lr * lr_factor(loop.lr_schedule, step, loop.steps)
        if parallel is None:
            picks = torch.randperm(len(train_eps), generator=gen)[: loop.batch_size].tolist()
            loss_gen = gen
        else:  # the same draw on every process, each takes its share; own negatives and dropout
            batch = torch.randperm(len(train_eps), generator=gen)[: loop.batch_size * parallel.world_size]
            picks = parallel.my_picks(batch.tolist())
            loss_gen = torch.Generator().manual_seed(parallel.step_seed(loop.seed, step, stream=0))
            torch.manual_seed(parallel.step_seed(loop.seed, step, stream=1))  # dropout
        out = kisa_loss(module, _batch(train_eps, picks, device), text.to(device), template.loss, loss_gen)
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        if parallel is not None:
            parallel.average_gradients(module)
        if loop.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(module.parameters(), loop.grad_clip)
        opt.step()
        step += 1
        last_loss = float(out["loss"].detach())
        if parallel is not None:  # the mean over the processes' shares of the batch
            last_loss = float(parallel.accelerator.reduce(out["loss"].detach().reshape(1), reduction="mean"))
        bar.update()
        if main and (step % loop.val_every == 0 or step == loop.steps):
            entry = {"step": step, "train_loss": last_loss}
            entry["val_loss"] = evaluate_loss(module, val_eps, text, template.loss, loop.batch_size, device)
            entry.update(
                {
                    f"val_{k}": v
                    for k, v in validation_scores(module, val_eps, text, template.peak, device).items()
                }
            )
            module.train()
            history.append(entry)
            if best is None or validation_score(entry) > validation_score(best):
                best = entry
                if loop.patience:
                    best_weights = {k: v.detach().clone() for k, v in module.state_dict().items()}
            bar.set_postfix(
                loss=f"{last_loss:.3f}",
                val_loss=f"{entry['val_loss']:.3f}",
                val_strict_f1=f"{entry['val_strict_f1_100']:.2f}",
            )
        if main and out_dir is not None and step % loop.save_every == 0 and step < loop.steps:
            save_checkpoint(out_dir, snapshot(step, final=False), module, opt, gen)
    bar.close()
    if not main:  # the main process selects the peaks and saves; wait until the checkpoint exists
        parallel.barrier()
        module.eval()
        return TrainResult(module, replace(template, step=step), history, step, main=False)
    if loop.patience and best_weights is not None:  # the weights of the best evaluation are kept
        module.load_state_dict(best_weights)
        train_info["early_stopping"] = {"best_step": best["step"], "stopped_at": step}
    final = snapshot(step, final=True)
    if refiner is not None and refiner.enabled:
        args = (len(template.library), replace(refiner, seed=loop.seed))
        if unlabelled:
            st = self_training or SelfTrainingConfig()
            given = []
            if st.source == "task":  # KISA aligned to each task's chain labels those episodes
                given = task_aligned_labels(module, text, final, unlabelled, st.task_separator)
            fitted = self_train_refiner(
                train_eps, val_eps, unlabelled, *args, st, template.state_stats, loop.progress, given
            )
        else:
            fitted = fit_refiner(train_eps, val_eps, *args, template.state_stats, loop.progress)
        attach_refiner(final, fitted)
    if out_dir is not None:
        save_checkpoint(out_dir, final, module, opt, gen)
        (out_dir / "history.json").write_text(json.dumps(history, indent=1) + "\n", encoding="utf-8")
    else:
        final.state_dict = {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
    if parallel is not None:
        parallel.barrier()
    module.eval()
    return TrainResult(module, final, history, step)


def attach_refiner(ckpt: KisaCheckpoint, fitted: FittedRefiner) -> None:
    """Store a fitted refiner in ``ckpt`` (saved as refiner.safetensors + config.json's ``refiner``)."""
    ckpt.refiner = {
        "temporal": fitted.module.config.to_dict(),
        "rule": fitted.rule.to_dict(),
        "train": fitted.info,
    }
    ckpt.refiner_state_dict = {k: v.detach().cpu().clone() for k, v in fitted.module.state_dict().items()}


# what a finished checkpoint must share with a run for that run to use it instead of training
_SAME_SETTINGS = (
    "vision_encoder",
    "text_encoder",
    "camera_key",
    "state_keys",
    "state_stats",
    "sampling",
    "skill_library_sha256",
    "temporal",
    "loss",
)


def load_finished(
    output_dir: str | Path,
    template: KisaCheckpoint,
    loop: LoopConfig,
    train_episodes: int,
    val_episodes: int,
    device: str | torch.device = "cpu",
    refiner: RefinerConfig | None = None,
    unlabelled_episodes: int = 0,
) -> TrainResult | None:
    """The training ``train_kisa`` finished in ``output_dir`` with these settings (its
    ``history.json`` is written last), or None when it never finished. Seeded training gives the
    same weights again, so an interrupted evaluation continues from what it had finished; a
    finished run with other settings is an error, never silently reused."""
    out_dir = Path(output_dir)
    if not (out_dir / "history.json").is_file():
        return None
    prev = load_checkpoint(out_dir)
    want, have = template.config_dict(), prev.config_dict()
    differ = [
        k
        for k in _SAME_SETTINGS
        if json.dumps(want[k], sort_keys=True) != json.dumps(have[k], sort_keys=True)
    ]
    run = {**asdict(loop), "train_episodes": train_episodes, "val_episodes": val_episodes}
    differ += [k for k, v in run.items() if k != "progress" and prev.train.get(k) != v]
    if bool(refiner is not None and refiner.enabled) != prev.has_refiner:
        differ.append("refiner")
    if prev.train.get("unlabelled_episodes", 0) != unlabelled_episodes:
        differ.append("unlabelled_episodes")
    if prev.train.get("augment") != template.train.get("augment"):
        differ.append("augment")
    if differ:
        raise CheckpointMismatchError(
            f"{out_dir} holds a KISA training with other settings ({', '.join(differ)}); pass "
            "--overwrite=true to train again, or choose another output_dir."
        )
    return TrainResult(prev.build_module(device), prev, list(prev.train.get("history", [])), prev.step)


def _check_resumable(prev: KisaCheckpoint, template: KisaCheckpoint) -> None:
    if prev.vision.id != template.vision.id or prev.text.id != template.text.id:
        raise CheckpointMismatchError(
            f"Cannot resume: the checkpoint was trained with {prev.vision.id} / {prev.text.id}, this run uses "
            f"{template.vision.id} / {template.text.id}."
        )
    if prev.temporal.to_dict() != template.temporal.to_dict():
        raise CheckpointMismatchError(
            f"Cannot resume: temporal sizes differ (checkpoint {prev.temporal.to_dict()}, run "
            f"{template.temporal.to_dict()})."
        )
    check_library(prev.library, template.library)


# ---- the command ---------------------------------------------------------------------------------


@dataclass
class TrainConfig:
    """``kisa-train``: train KISA on a LeRobot dataset with ground-truth annotations.

    The defaults are the best measured library-wide annotator (docs/results.md, issue 18): both
    Playtable / CALVIN cameras, the frame-to-frame change, the robot's state, width 128, the loss
    without history and reversal negatives at alpha 1, early stopping. The paper's method:
    ``--camera_key=observation.images.static --motion=false --state_keys=null --width=256``, the
    paper's loss (``--loss.alpha=0.1 --loss.use_history_negatives=true
    --loss.use_reversal_negatives=true``) and loop (see ``LoopConfig``).
    """

    dataset_root: str = "outputs/playtable_demos/train"
    repo_id: str | None = None
    # held-out split: a second dataset, or else this fraction of the training dataset's episodes
    val_root: str | None = None
    val_fraction: float = 0.2
    # episodes without labels (any label columns they carry are never read): the offline refiner
    # self-trains on its confident pseudo-labels of them (kisa_lerobot.pipeline.self_training)
    unlabeled_root: str | None = None
    self_training: SelfTrainingConfig = field(default_factory=SelfTrainingConfig)
    # one camera, or several joined with '+' (their embeddings are concatenated per frame)
    camera_key: str = "observation.images.static+observation.images.gripper"
    # augmented views of every training episode join training (embedded once, cached per view);
    # see kisa_lerobot.encoders.augment
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    # skill library JSON; default: the dataset's meta/skills.json (needed for datasets labelled only
    # with language_persistent subtask rows by other tools)
    skill_library: str | None = None
    # subtask rows in other words (another tool's or a person's): mapped to the nearest skill by text
    # embedding, or left unknown (their episodes skipped); see kisa_lerobot.pipeline.label_mapping
    labels: LabelMappingConfig = field(default_factory=LabelMappingConfig)
    output_dir: str = "outputs/kisa/checkpoint"
    cache_dir: str | None = "outputs/kisa/embedding_cache"
    vision_encoder: str = "efficientnet-lite0"
    vision_weights: str | None = None
    image_size: int | None = 112
    text_encoder: str = "minilm"
    text_weights: str | None = None
    # paper protocol: every episode resampled to 100 frames (None = native frames, or use stride)
    num_frames: int | None = 100
    stride: int | None = None
    num_layers: int = 2
    num_heads: int = 4
    width: int = 128
    dropout: float = 0.1
    temporal: bool = True  # False = the "w/o temporal module" ablation (per-frame MLP)
    motion: bool = True  # also feed x_i - x_{i-1} to the temporal module (False: the paper's input)
    # the robot's own state as a second stream: float features of the dataset joined with '+',
    # normalised with the training dataset's stats; kisa-annotate reads the same keys. null = vision
    # only (the paper). Never observation.environment_state on Playtable (the task oracle reads it).
    state_keys: str | None = "observation.state"
    loss: LossConfig = field(default_factory=library_wide_loss)
    peak: PeakConfig = field(default_factory=PeakConfig)
    peak_search: PeakSearchConfig = field(default_factory=PeakSearchConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    # the offline refiner (bidirectional, reads the whole episode) trained after KISA, used by
    # kisa-annotate without --align_to_task; --refiner.enabled=false = KISA's peaks only (the paper)
    refiner: RefinerConfig = field(default_factory=RefinerConfig)
    resume: bool = False
    device: str = "auto"
    torch_threads: int | None = None


def make_template(
    cfg: TrainConfig,
    vision_encoder,
    text_encoder,
    library,
    extra: dict | None = None,
    state_stats: dict[str, list[float]] | None = None,
) -> KisaCheckpoint:
    """The checkpoint a training run fills in; ``state_stats`` ({"mean", "std"} of the training
    dataset's state features) is required with ``cfg.state_keys``."""
    from kisa_lerobot.encoders.embed import split_camera_key
    from kisa_lerobot.encoders.sampling import FrameSampling

    temporal = TemporalConfig(
        input_dim=int(vision_encoder.dim) * len(split_camera_key(cfg.camera_key)),
        text_dim=int(text_encoder.dim),
        num_layers=cfg.num_layers,
        num_heads=cfg.num_heads,
        width=cfg.width,
        dropout=cfg.dropout,
        temporal=cfg.temporal,
        motion=cfg.motion,
        state_dim=len(state_stats["mean"]) if cfg.state_keys else 0,
    )
    if cfg.state_keys and not state_stats:
        raise ValueError(
            "state_keys are set but no state statistics were given (prepare_training_data has them)."
        )
    return KisaCheckpoint(
        vision=EncoderSpec.of_vision(cfg.vision_encoder, vision_encoder, cfg.vision_weights),
        text=EncoderSpec.of_text(cfg.text_encoder, text_encoder, cfg.text_weights),
        camera_key=cfg.camera_key,
        library=library,
        temporal=temporal,
        loss=cfg.loss,
        peak=cfg.peak,
        sampling=FrameSampling(stride=cfg.stride, num_frames=cfg.num_frames),
        state_dict={},
        text_embeddings=torch.zeros(0),
        train=dict(extra or {}),
        state_keys=cfg.state_keys or None,
        state_stats=state_stats if cfg.state_keys else None,
    )


@dataclass
class PreparedData:
    train: list[LabelledEpisode]
    val: list[LabelledEpisode]
    library: Any
    text_embeddings: torch.Tensor
    info: dict
    state_stats: dict[str, list[float]] | None = None  # {"mean", "std"} of the training dataset's state
    unlabelled: list[UnlabelledEpisode] = field(default_factory=list)  # --unlabeled_root's episodes


def prepare_training_data(cfg: TrainConfig, vision_encoder, text_encoder) -> PreparedData:
    """Open the dataset(s), read ground truth and the library, embed every episode once (cached)."""
    from kisa_lerobot.data import SkillLibrary, open_dataset, read_annotations, read_skill_library
    from kisa_lerobot.data.columns import SKILLS_META_FILE
    from kisa_lerobot.data.ground_truth import reads_rows, subtask_text_counts
    from kisa_lerobot.encoders.cache import EmbeddingCache
    from kisa_lerobot.encoders.sampling import FrameSampling
    from kisa_lerobot.pipeline.episodes import load_labelled_episodes, split_episodes

    sampling = FrameSampling(stride=cfg.stride, num_frames=cfg.num_frames)
    cache = EmbeddingCache(cfg.cache_dir) if cfg.cache_dir else None
    ds = open_dataset(cfg.repo_id, root=cfg.dataset_root)
    val_ds = open_dataset(None, root=cfg.val_root) if cfg.val_root else ds
    given = SkillLibrary.load(cfg.skill_library) if cfg.skill_library else None
    known = given  # the library, once it can be read (read_annotations names a missing one better)
    if known is None and (Path(ds.root) / SKILLS_META_FILE).is_file():
        known = read_skill_library(ds.root)
    mapping = None
    row_sources = [d for d in ([ds] if val_ds is ds else [ds, val_ds]) if reads_rows(d)]
    if row_sources and known is not None:
        counts = sum((subtask_text_counts(d) for d in row_sources), Counter())
        mapping = map_subtask_texts(counts, known, text_encoder, cfg.labels)
    text_map = mapping.skills if mapping is not None else None
    truth = read_annotations(ds, known, text_map=text_map)  # NoAnnotationsError first: the clearer message
    library = known if known is not None else read_skill_library(ds.root)
    if cfg.val_root:
        val_truth = read_annotations(val_ds, library, text_map=text_map)
        if given is None:
            check_library(library, read_skill_library(val_ds.root))
        train_ids, val_ids = sorted(truth), sorted(val_truth)
    else:
        val_truth = truth
        train_ids, val_ids = split_episodes(sorted(truth), cfg.val_fraction, cfg.loop.seed)
    state_stats = None
    if cfg.state_keys:  # both splits checked before anything is embedded
        from kisa_lerobot.data.state import check_state_keys, state_statistics

        check_state_keys(val_ds, cfg.state_keys)
        mean, std = state_statistics(ds, cfg.state_keys)
        state_stats = {"mean": mean.tolist(), "std": std.tolist()}

    def load(dataset, annotations, ids, augmentation=None):
        return load_labelled_episodes(
            dataset,
            annotations,
            vision_encoder,
            cfg.camera_key,
            sampling,
            cache,
            ids,
            cfg.loop.progress,
            cfg.state_keys,
            augmentation,
        )

    train = load(ds, truth, train_ids)
    plain = len(train)
    kept = [e.episode_index for e in train]  # episodes with unlabelled frames are skipped once
    for v in range(cfg.augment.views):  # the same episodes and labels, another look
        train += load(ds, truth, kept, cfg.augment.view(v))
    val = load(val_ds, val_truth, val_ids)
    text = text_encoder.encode_texts(list(library.texts))
    unlabelled = []
    if cfg.unlabeled_root:
        from kisa_lerobot.pipeline.self_training import load_unlabelled_episodes

        unlabelled = load_unlabelled_episodes(
            open_dataset(None, root=cfg.unlabeled_root),
            vision_encoder,
            cfg.camera_key,
            sampling,
            cache,
            cfg.loop.progress,
            cfg.state_keys,
        )
    info = {
        "dataset_root": str(Path(cfg.dataset_root).resolve()),
        "dataset_repo_id": ds.repo_id,
        "val_source": str(Path(cfg.val_root).resolve())
        if cfg.val_root
        else f"fraction {cfg.val_fraction} of dataset",
        "val_episode_indices": [e.episode_index for e in val],
    }
    if mapping is not None:
        info["label_mapping"] = mapping.summary()
    if cfg.unlabeled_root:
        info["unlabeled_root"] = str(Path(cfg.unlabeled_root).resolve())
    if cfg.augment.views:
        info["augment"] = {
            **asdict(cfg.augment),
            "plain_episodes": plain,
            "augmented_episodes": len(train) - plain,
        }
    return PreparedData(train, val, library, text, info, state_stats, unlabelled)


def build_encoders(cfg, device: torch.device):
    from kisa_lerobot.encoders.registry import make_text_encoder, make_vision_encoder

    vision = make_vision_encoder(cfg.vision_encoder, cfg.vision_weights, cfg.image_size, device=str(device))
    text = make_text_encoder(cfg.text_encoder, cfg.text_weights, device=str(device))
    return vision, text


def preflight(cfg: TrainConfig, *roots: str | None) -> None:
    """Check the local dataset folders and the camera keys before any model is loaded (a user with a
    typo should not wait for the encoders to find out)."""
    from kisa_lerobot.pipeline.streaming import check_local_camera

    for root in (cfg.dataset_root, cfg.val_root, cfg.unlabeled_root, *roots):
        if root is not None:
            check_local_camera(root, cfg.camera_key)


def run_training(cfg: TrainConfig, vision_encoder=None, text_encoder=None) -> TrainResult:
    """The whole ``kisa-train`` job; encoders can be passed in (tests, evaluation) to avoid reloading.
    Under ``accelerate launch`` with several processes it trains data-parallel (``data_parallel``)."""
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    out_dir = Path(cfg.output_dir)
    if out_dir.exists() and not cfg.resume and any(out_dir.iterdir()):
        raise OutputExistsError(
            f"{out_dir} already exists; pass resume=true to continue that run or choose another output_dir."
        )
    preflight(cfg)
    parallel = DataParallel.from_environment(cfg.device)
    device = resolve_device(cfg.device) if parallel is None else parallel.device
    if vision_encoder is None or text_encoder is None:
        v, t = build_encoders(cfg, device)
        vision_encoder, text_encoder = vision_encoder or v, text_encoder or t
    if parallel is not None and not parallel.is_main:  # one progress bar, the main process's
        cfg = replace(cfg, loop=replace(cfg.loop, progress=False))
    with main_first(parallel):  # the main process fills the embedding cache, the others read it
        data = prepare_training_data(cfg, vision_encoder, text_encoder)
    template = make_template(cfg, vision_encoder, text_encoder, data.library, data.info, data.state_stats)
    return train_kisa(
        data.train,
        data.val,
        data.text_embeddings,
        template,
        cfg.loop,
        output_dir=out_dir,
        resume=cfg.resume,
        device=device,
        peak_search=cfg.peak_search,
        parallel=parallel,
        refiner=cfg.refiner,
        unlabelled=data.unlabelled,
        self_training=cfg.self_training,
    )


def summarize(result: TrainResult) -> str:
    last = result.history[-1] if result.history else {}
    peak = result.checkpoint.peak
    return (
        f"step {result.step}: train loss {last.get('train_loss', float('nan')):.4f}, val loss "
        f"{last.get('val_loss', float('nan')):.4f}, val F1@100 {last.get('val_f1_100', float('nan')):.3f}; "
        f"peaks chosen on validation: distance={peak.distance}, prominence={peak.prominence}, "
        f"smoothing={peak.smoothing} (val F1@100 {result.checkpoint.peak_selection.get('val_f1_100', np.nan):.3f})"
        + _chain_summary(result.checkpoint.chain_alignment)
        + _self_training_summary(result.checkpoint.refiner)
        + (
            f"\n{describe(result.checkpoint.train['label_mapping'])}"
            if "label_mapping" in result.checkpoint.train
            else ""
        )
    )


def _self_training_summary(refiner: dict | None) -> str:
    doc = (refiner or {}).get("train", {}).get("self_training")
    if not doc:
        return ""
    kept = doc["rounds"][doc["kept_round"]]
    return (
        f"\nself-training on {doc['unlabelled_episodes']} unlabelled episodes: round {doc['kept_round']} of "
        f"{len(doc['rounds']) - 1} kept ({kept['pseudo_episodes']} pseudo-labelled), validation score "
        f"{doc['rounds'][0]['val_score']:.3f} -> {kept['val_score']:.3f}"
    )


def _chain_summary(doc: dict) -> str:
    if not doc:
        return ""
    cfg, sel = doc["config"], doc["selection"]
    return (
        f"; chain alignment (--align_to_task) chosen on validation: temperature={cfg['temperature']}, "
        f"duration_weight={cfg['duration_weight']} (val top-1 {sel['val_top1']:.3f})"
    )

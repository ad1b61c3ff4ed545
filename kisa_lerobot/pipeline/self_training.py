"""Self-training the offline refiner on unlabelled episodes: labels from a few demos, data from many.

A user labels tens of episodes and has hundreds more unlabelled. After the refiner is fitted on the
labelled ones, each round it labels the unlabelled episodes itself, keeps those it is confident
about, and is fitted again from scratch on the labelled episodes plus those pseudo-labelled ones.

An episode's confidence is the mean, over its sampled frames, of the refiner's probability of the
skill its segmentation gives the frame. Which confidence is enough is decided on the labelled
validation split, never on the unlabelled episodes: the validation episodes are sorted by the same
confidence and the threshold is the lowest one at which the episodes above it still score at least
``min_score`` (mean of strict F1@100 and top-1, the early-stopping criterion); by default that bar
is halfway between the refiner's own validation score and 1, so a weak refiner keeps the labels it
is markedly better at and a strong one only near-perfect ones. A round is kept only
when the refitted refiner scores better on validation than the one before it, so a round that learns
from its own mistakes is discarded rather than stored. The unlabelled episodes' label columns, if
they have any, are never read: only their frame embeddings, robot state and task string.

``source="task"``: an unlabelled episode whose task string lists library skills ("open the drawer,
then push the red block left", as Playtable's demos and many play datasets carry) is labelled by
KISA aligned to that chain (``kisa-annotate --align_to_task``: the order is given, the alignment
places the boundaries) and joins every round; the episodes whose task lists no library skills still
go through the refiner's confidence filter.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
import torch

from kisa_lerobot.cli import ConfigError
from kisa_lerobot.metrics import selection_score
from kisa_lerobot.model.chain_alignment import (
    DEFAULT_SEPARATOR,
    TaskNotInLibraryError,
    align_chain,
    parse_chain,
)
from kisa_lerobot.model.inference import Segmentation
from kisa_lerobot.model.refiner import RefinerConfig, refined_segmentation, refiner_probabilities
from kisa_lerobot.pipeline.episodes import LabelledEpisode, sampled_segments
from kisa_lerobot.pipeline.predict import prediction_metrics, similarity_curves, to_native
from kisa_lerobot.pipeline.refinement import FittedRefiner, fit_refiner

log = logging.getLogger(__name__)


SOURCES = ("refiner", "task")


@dataclass
class SelfTrainingConfig:
    """``kisa-train --self_training.*``: used when ``--unlabeled_root`` is given."""

    rounds: int = 2  # refits on labelled + pseudo-labelled episodes (each kept only if validation improves)
    # least validation score (mean of strict F1@100 and top-1) of the episodes above the threshold;
    # null = halfway between the refiner's own validation score and 1
    min_score: float | None = None
    # "refiner": the refiner's confident labels only; "task": episodes whose task string lists library
    # skills are labelled by KISA aligned to that chain, the others as with "refiner"
    source: str = "refiner"
    task_separator: str = DEFAULT_SEPARATOR
    # whether pseudo-labels also train the refiner's keyframe head (False: their names only, the
    # boundaries learnt from the labelled episodes alone; the better of the two in docs/results.md)
    pseudo_boundaries: bool = False

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ConfigError(f"--self_training.source={self.source!r} is not one of {SOURCES}.")
        if self.rounds < 1:
            raise ConfigError(f"--self_training.rounds must be >= 1, got {self.rounds}.")
        if self.min_score is not None and not 0.0 < self.min_score <= 1.0:
            raise ConfigError(f"--self_training.min_score must be in (0, 1], got {self.min_score}.")


@dataclass
class UnlabelledEpisode:
    """An episode with frame embeddings (and state) but no labels: what self-training reads."""

    episode_index: int
    indices: np.ndarray
    embeddings: torch.Tensor
    states: torch.Tensor | None = None
    task: str | None = None

    @property
    def inputs(self) -> torch.Tensor:
        return self.embeddings if self.states is None else torch.cat([self.embeddings, self.states], dim=-1)

    @property
    def length(self) -> int:
        return int(self.indices[-1]) + 1


def load_unlabelled_episodes(
    dataset,
    vision_encoder,
    camera_key: str,
    sampling,
    cache=None,
    progress: bool = True,
    state_keys=None,
    episodes: list[int] | None = None,
) -> list[UnlabelledEpisode]:
    """The episodes of ``dataset`` (default: all) embedded (through ``cache``), with their state at
    the sampled frames when ``state_keys`` are given; nothing else of the dataset is read."""
    from kisa_lerobot.data.dataset_io import episode_task
    from kisa_lerobot.data.state import check_state_keys, episode_states
    from kisa_lerobot.encoders.embed import embed_dataset_episodes
    from kisa_lerobot.pipeline.episodes import check_finite_embeddings
    from kisa_lerobot.pipeline.streaming import check_camera

    check_camera(dataset, camera_key)
    wanted = episodes
    if wanted is None:
        wanted = (
            list(range(dataset.meta.total_episodes)) if dataset.episodes is None else list(dataset.episodes)
        )
    states = {}
    if state_keys:
        check_state_keys(dataset, state_keys)
        states = episode_states(dataset, state_keys, wanted)
    out = []
    stream = embed_dataset_episodes(
        dataset, vision_encoder, camera_key, sampling, cache, episodes=wanted, progress=progress
    )
    for ep_idx, indices, emb in stream:
        check_finite_embeddings(emb, ep_idx, dataset.repo_id)
        if len(indices) < 2:
            continue
        state = torch.from_numpy(states[int(ep_idx)][indices]) if state_keys else None
        task = episode_task(dataset, int(ep_idx))
        out.append(UnlabelledEpisode(int(ep_idx), np.asarray(indices), emb.float(), state, task))
    return out


def _segment(fitted: FittedRefiner, episode):
    """(sampled-timeline segmentation, its confidence) of one episode under ``fitted``."""
    log_probs, key_probs = refiner_probabilities(fitted.module, episode.inputs)
    seg = refined_segmentation(log_probs, key_probs, fitted.rule)
    frame_skill = seg.frame_skills()
    confidence = float(np.exp(log_probs[np.arange(len(frame_skill)), frame_skill]).mean())
    return seg, confidence


def confidence_threshold(fitted: FittedRefiner, val: list[LabelledEpisode], min_score: float) -> float:
    """The lowest confidence at which the validation episodes above it score at least ``min_score``
    on average (``inf`` when not even the most confident one does)."""
    scored = []
    for e in val:
        seg, conf = _segment(fitted, e)
        scored.append(
            (conf, selection_score(prediction_metrics(to_native(seg, e.indices, e.length), e.truth, True)))
        )
    scored.sort(key=lambda cs: -cs[0])
    means = np.cumsum([s for _, s in scored]) / np.arange(1, len(scored) + 1)
    ok = np.flatnonzero(means >= min_score)
    return float(scored[int(ok[-1])][0]) if ok.size else float("inf")


def _labelled(e: UnlabelledEpisode, seg: Segmentation) -> LabelledEpisode:
    """``e`` as a training episode whose ground truth is ``seg`` (on the sampled timeline)."""
    truth = to_native(seg, e.indices, e.length).to_annotation(e.episode_index)
    segments = sampled_segments(truth, e.indices)
    return LabelledEpisode(
        e.episode_index, e.indices, e.embeddings, truth, segments, e.states, boundaries=False
    )


def pseudo_label(
    fitted: FittedRefiner, unlabelled: list[UnlabelledEpisode], threshold: float
) -> list[LabelledEpisode]:
    """The unlabelled episodes ``fitted`` labels with at least ``threshold`` confidence, as training
    episodes whose ground truth is the refiner's own segmentation."""
    out = []
    for e in unlabelled:
        seg, conf = _segment(fitted, e)
        if conf >= threshold:
            out.append(_labelled(e, seg))
    return out


def task_aligned_labels(
    module, text_embeddings: torch.Tensor, checkpoint, unlabelled: list[UnlabelledEpisode], separator: str
) -> list[LabelledEpisode]:
    """The unlabelled episodes whose task string chains library skills, labelled by KISA (``module``
    and the chain alignment fitted in ``checkpoint``) aligned to that chain."""
    prior, align = checkpoint.chain_aligner()
    aliases = checkpoint.library.aliases()
    chained = []
    for e in unlabelled:
        try:
            chained.append((e, parse_chain(e.task or "", aliases, separator)))
        except TaskNotInLibraryError:
            continue
    sims = similarity_curves(module, [e for e, _ in chained], text_embeddings)
    return [
        _labelled(e, align_chain(sim, order, e.indices, prior, align))
        for (e, order), sim in zip(chained, sims, strict=True)
    ]


def self_train_refiner(
    train: list[LabelledEpisode],
    val: list[LabelledEpisode],
    unlabelled: list[UnlabelledEpisode],
    num_skills: int,
    refiner: RefinerConfig,
    config: SelfTrainingConfig,
    state_stats: dict[str, list[float]] | None = None,
    progress: bool = True,
    task_labelled: list[LabelledEpisode] = (),
) -> FittedRefiner:
    """The refiner fitted on ``train``, then refitted on ``train`` plus its confident pseudo-labels of
    ``unlabelled`` for up to ``config.rounds`` rounds; the best on ``val`` is returned, with every
    round's threshold, episode count and validation score in ``info["self_training"]``.
    ``task_labelled``: unlabelled episodes already labelled (``task_aligned_labels``); they join
    every round and are left out of the confidence filter."""
    best = fit_refiner(train, val, num_skills, refiner, state_stats, progress)
    done = {e.episode_index for e in task_labelled}
    pool = [e for e in unlabelled if e.episode_index not in done]
    rounds = [{"round": 0, "pseudo_episodes": 0, "threshold": None, "val_score": best.info["val_score"]}]
    kept_round = 0
    for r in range(1, config.rounds + 1):
        if r > 1 and not pool:  # everything was task-labelled: another round would refit the same set
            break
        bar = config.min_score if config.min_score is not None else (1.0 + best.info["val_score"]) / 2
        threshold = confidence_threshold(best, val, bar)
        confident = pseudo_label(best, pool, threshold) if np.isfinite(threshold) else []
        pseudo = [*task_labelled, *confident]
        entry = {"round": r, "min_score": bar, "threshold": threshold if np.isfinite(threshold) else None}
        entry["pseudo_episodes"] = len(pseudo)
        entry["task_labelled"] = len(task_labelled)
        if not pseudo:
            entry["kept"] = False
            rounds.append(entry)
            log.info(
                "self-training round %d: no unlabelled episode above %s confidence; stopped", r, threshold
            )
            break
        if config.pseudo_boundaries:
            pseudo = [replace(p, boundaries=True) for p in pseudo]
        fitted = fit_refiner(
            train + pseudo, val, num_skills, replace(refiner, seed=refiner.seed + r), state_stats, progress
        )
        entry.update(
            val_score=fitted.info["val_score"], kept=fitted.info["val_score"] > best.info["val_score"]
        )
        rounds.append(entry)
        log.info(
            "self-training round %d: %d of %d unlabelled episodes above %s confidence, validation %.4f (%s)",
            r,
            len(pseudo),
            len(unlabelled),
            threshold,
            fitted.info["val_score"],
            "kept" if entry["kept"] else "discarded, stopped",
        )
        if not entry["kept"]:
            break
        best, kept_round = fitted, r
    best.info["self_training"] = {
        "unlabelled_episodes": len(unlabelled),
        "min_score": config.min_score,
        "source": config.source,
        "pseudo_boundaries": config.pseudo_boundaries,
        "rounds": rounds,
        "kept_round": kept_round,
    }
    return best

"""From a method's output on the sampled timeline to native-frame predictions and metrics.

Every method (KISA, FT-, UVD, KTS) runs on the same sampled frame embeddings and returns a
``Segmentation`` whose keyframes are sampled positions. ``to_native`` maps it back: keyframe ``k``
becomes native frame ``indices[k]`` (the last sampled position is the last native frame, so the last
frame still closes the last segment) and the per-frame confidence is linearly interpolated between
sampled frames. The peak-parameter and chain-alignment searches live here too because they are the
same computation: they must only ever be called on validation episodes.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

import numpy as np
import torch
import torch.nn.functional as F

from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.metrics import aggregate, episode_metrics
from kisa_lerobot.model.chain_alignment import ChainAlignConfig, DurationPrior, align_chain
from kisa_lerobot.model.inference import PeakConfig, Segmentation, segment_from_similarity


def to_native(seg: Segmentation, indices: np.ndarray, length: int) -> Segmentation:
    """The same segmentation on the episode's ``length`` native frames."""
    indices = np.asarray(indices, dtype=np.int64)
    if seg.length != len(indices) or indices[-1] != length - 1 or indices[0] != 0:
        raise ValueError(
            f"A segmentation of {seg.length} sampled frames cannot be mapped with {len(indices)} indices "
            f"onto {length} native frames (indices must run from 0 to {length - 1})."
        )
    kf = indices[seg.keyframes]
    conf = np.interp(np.arange(length), indices, seg.frame_confidence).astype(np.float32)
    return Segmentation(length, kf, seg.segment_skills, conf)


def prediction_metrics(
    pred: Segmentation | EpisodeAnnotation, truth: EpisodeAnnotation, with_skills: bool, mirror_of=None
) -> dict[str, float]:
    """Table-1 figures of one episode's native-frame prediction (a ``Segmentation`` or an annotation
    written by any annotator): ``*_100`` = paper protocol, ``*_native`` = frames; ``strict_*`` on
    interior keyframes beside the paper-compatible all-keyframe figures; ``mirror_of``: the
    library's ``metrics.mirror_partners``, for the mirror-pair error."""
    skills = pred.skill_index if isinstance(pred, EpisodeAnnotation) else pred.frame_skills()
    return episode_metrics(
        pred.keyframes,
        truth.keyframes,
        truth.length,
        np.asarray(skills) if with_skills else None,
        np.asarray(truth.skill_index) if with_skills else None,
        mirror_of=mirror_of,
    )


@torch.no_grad()
def similarity_curves(module, episodes, text_embeddings: torch.Tensor, device="cpu") -> list[np.ndarray]:
    """Per episode, cosine similarity [T', S] of the module's outputs to every skill text
    (one causal forward pass per episode over ``ep.inputs``: frame features, then any state stream)."""
    module.eval()
    text = F.normalize(text_embeddings.float().to(device), dim=-1)
    out = []
    for ep in episodes:
        v = module(ep.inputs.float()[None].to(device))[0]
        out.append((F.normalize(v, dim=-1) @ text.T).double().cpu().numpy())
    return out


PEAK_CRITERIA = {
    "f1": "max mean f1_100 on validation, then min number_error",
    "strict_f1": "max mean strict_f1_100 on validation, then min number_error",
    "f1_top1": "max mean of (f1_100, top1) on validation, then min number_error",
}


@dataclass
class PeakSearchConfig:
    """Grid of peak-picking parameters tried on the validation split (distances in sampled frames,
    prominences in cosine units, Gaussian smoothing sigma in sampled frames). ``criterion``: ``f1``
    ranks by F1@100 alone; ``strict_f1`` by the strict F1@100 (interior keyframes, no free last-frame
    match); ``f1_top1`` by the mean of F1@100 and per-frame top-1, for labels a policy reads frame by
    frame (it tends to choose more, shorter segments)."""

    criterion: str = "f1"
    distances: list[int] = field(default_factory=lambda: [2, 3, 4, 6, 8])
    prominences: list[float] = field(default_factory=lambda: [0.005, 0.01, 0.02, 0.05, 0.1, 0.2])
    smoothings: list[float] = field(default_factory=lambda: [0.0, 1.0])


def select_peak_config(
    sims: list[np.ndarray], episodes, search: PeakSearchConfig, base: PeakConfig | None = None
) -> tuple[PeakConfig, dict]:
    """The grid point with the best mean F1 (100-frame protocol), or with ``search.criterion =
    "f1_top1"`` the best mean of F1 and top-1, on the given VALIDATION episodes; ties go to the lower
    number error, then to the earlier grid point. Returns the config and a
    summary (best score, grid size, number of episodes)."""
    if not episodes:
        raise ValueError("Peak parameters are chosen on validation episodes; none were given.")
    if search.criterion not in PEAK_CRITERIA:
        raise ValueError(f"peak_search.criterion={search.criterion!r} is not one of {sorted(PEAK_CRITERIA)}.")
    with_skills = search.criterion == "f1_top1"
    base = base or PeakConfig()
    best, best_key, tried = None, None, 0
    for d, p, s in itertools.product(search.distances, search.prominences, search.smoothings):
        cfg = replace(base, distance=int(d), prominence=float(p), smoothing=float(s))
        rows = []
        for sim, ep in zip(sims, episodes, strict=True):
            pred = to_native(segment_from_similarity(sim, cfg), ep.indices, ep.length)
            rows.append(prediction_metrics(pred, ep.truth, with_skills=with_skills))
        stats = aggregate(rows)
        score = stats["strict_f1_100" if search.criterion == "strict_f1" else "f1_100"]["mean"]
        if with_skills:
            score = 0.5 * (score + stats["top1"]["mean"])
        key = (score, -stats["number_error"]["mean"])
        tried += 1
        if best_key is None or key > best_key:
            best, best_key, best_stats = cfg, key, stats
    summary = {
        "criterion": PEAK_CRITERIA[search.criterion],
        "val_score": best_key[0],
        "val_f1_100": best_stats["f1_100"]["mean"],
        "val_strict_f1_100": best_stats["strict_f1_100"]["mean"],
        **({"val_top1": best_stats["top1"]["mean"]} if with_skills else {}),
        "val_number_error": -best_key[1],
        "grid_points": tried,
        "val_episodes": len(episodes),
        "grid": {
            "distances": list(search.distances),
            "prominences": list(search.prominences),
            "smoothings": list(search.smoothings),
        },
    }
    return best, summary


@dataclass
class ChainSearchConfig:
    """Grid of chain-alignment parameters tried on the validation split (see
    ``kisa_lerobot.model.chain_alignment``)."""

    temperatures: list[float] = field(default_factory=lambda: [0.03, 0.1, 0.3])
    duration_weights: list[float] = field(default_factory=lambda: [0.0, 0.3, 1.0, 3.0])


def truth_order(ep) -> list[int]:
    """The skills of a labelled episode's ground-truth segments in order: what an instruction that
    lists the episode's subtasks would name (unknown segments left out)."""
    return [int(s.skill) for s in ep.truth.segments if s.skill >= 0]


def select_chain_alignment(
    sims: list[np.ndarray], episodes, prior: DurationPrior, search: ChainSearchConfig
) -> tuple[ChainAlignConfig, dict]:
    """The grid point with the best mean per-frame top-1 (then F1@100) on the given VALIDATION
    episodes when each is aligned to its ground-truth order of skills. Returns the config and a
    summary."""
    if not episodes:
        raise ValueError("Chain-alignment parameters are chosen on validation episodes; none were given.")
    best, best_key, best_stats = None, None, None
    for temp, weight in itertools.product(search.temperatures, search.duration_weights):
        cfg = ChainAlignConfig(float(temp), float(weight))
        rows = [
            prediction_metrics(
                to_native(align_chain(sim, truth_order(ep), ep.indices, prior, cfg), ep.indices, ep.length),
                ep.truth,
                with_skills=True,
            )
            for sim, ep in zip(sims, episodes, strict=True)
        ]
        stats = aggregate(rows)
        key = (stats["top1"]["mean"], stats["f1_100"]["mean"])
        if best_key is None or key > best_key:
            best, best_key, best_stats = cfg, key, stats
    summary = {
        "criterion": "max mean top1 on validation, then f1_100",
        "val_top1": best_stats["top1"]["mean"],
        "val_f1_100": best_stats["f1_100"]["mean"],
        "val_episodes": len(episodes),
        "grid": {
            "temperatures": list(search.temperatures),
            "duration_weights": list(search.duration_weights),
        },
    }
    return best, summary

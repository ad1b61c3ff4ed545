"""Labelled episodes as sequences of cached frame embeddings: what training and evaluation consume.

Every episode is embedded once (through ``EmbeddingCache``, so later epochs, seeds and evaluation
runs never re-run the vision encoder), optionally on a resampled timeline (``FrameSampling``; the
paper uses 100 frames per video). Ground-truth segments are mapped onto that timeline: a sampled
position belongs to the segment that contains its native frame, so segments stay contiguous and the
last sampled position of a segment is its terminal keyframe there. Segments that receive no sampled
frame (shorter than the sampling step) disappear from the sampled timeline; the native ground truth
is kept for the metrics.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
import torch

from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.data.columns import UNKNOWN_SKILL
from kisa_lerobot.encoders.base import NonFiniteEmbeddingError
from kisa_lerobot.encoders.sampling import FrameSampling

log = logging.getLogger(__name__)


@dataclass
class LabelledEpisode:
    """One episode: sampled frame embeddings + ground truth on both timelines.

    indices:    int64 [T'] native frame indices that were embedded (first and last always included)
    embeddings: float32 [T', Dv]
    truth:      the native ground-truth annotation (length = native frames)
    segments:   (start, end, skill) on the sampled timeline, contiguous from 0 to T'-1
    states:     float32 [T', Ds] robot state at the sampled frames (``state_keys``), None = vision only
    boundaries: whether the segment boundaries are trusted (False: a pseudo-label's, which trains the
                refiner's skill head only; see ``kisa_lerobot.pipeline.self_training``)
    """

    episode_index: int
    indices: np.ndarray
    embeddings: torch.Tensor
    truth: EpisodeAnnotation
    segments: list[tuple[int, int, int]]
    states: torch.Tensor | None = None
    boundaries: bool = True

    @property
    def inputs(self) -> torch.Tensor:
        """What KISA's temporal module reads per frame: the frame embeddings, then the state stream."""
        return self.embeddings if self.states is None else torch.cat([self.embeddings, self.states], dim=-1)

    @property
    def length(self) -> int:
        return int(self.truth.length)

    @property
    def sampled_skills(self) -> np.ndarray:
        return np.asarray(self.truth.skill_index)[self.indices]


def vision_only(episodes: list[LabelledEpisode]) -> list[LabelledEpisode]:
    """The same episodes without their state stream (for the baselines, which read frame features)."""
    return [replace(e, states=None) for e in episodes]


def sampled_segments(truth: EpisodeAnnotation, indices: np.ndarray) -> list[tuple[int, int, int]]:
    """Ground-truth segments on the sampled timeline given by ``indices`` (see module docstring)."""
    out = []
    positions = np.arange(len(indices))
    for seg in truth.segments:
        inside = positions[(indices >= seg.start) & (indices <= seg.end)]
        if inside.size:
            out.append((int(inside[0]), int(inside[-1]), int(seg.skill)))
    return out


def check_finite_embeddings(emb: torch.Tensor, episode_index: int, where: str) -> None:
    if not torch.isfinite(emb).all():
        bad = int((~torch.isfinite(emb)).any(dim=-1).sum())
        raise NonFiniteEmbeddingError(
            f"Episode {episode_index} of {where}: {bad} of {emb.shape[0]} frame embeddings contain NaN or "
            "inf. Delete the embedding cache folder (it may be corrupt) and check the vision encoder's weights."
        )


def load_labelled_episodes(
    dataset,
    annotations: dict[int, EpisodeAnnotation],
    vision_encoder,
    camera_key: str,
    sampling: FrameSampling,
    cache=None,
    episodes: list[int] | None = None,
    progress: bool = True,
    state_keys: str | None = None,
    augmentation=None,
) -> list[LabelledEpisode]:
    """Embed (or read from ``cache``) the given episodes and pair them with their ground truth;
    with ``state_keys`` also read those float features at the sampled frames (``states``); with
    ``augmentation`` (an ``encoders.augment.FrameAugmentation``) that view of the frames.

    Episodes with frames of unknown skill or fewer than 2 sampled frames cannot be trained on; they
    are skipped with a warning (the count is logged).
    """
    from kisa_lerobot.data.state import episode_states
    from kisa_lerobot.encoders.embed import embed_dataset_episodes
    from kisa_lerobot.pipeline.streaming import check_camera

    check_camera(dataset, camera_key)
    wanted = sorted(annotations) if episodes is None else [int(e) for e in episodes]
    states = episode_states(dataset, state_keys, wanted) if state_keys else {}  # before any decoding
    out, skipped = [], []
    stream = embed_dataset_episodes(
        dataset,
        vision_encoder,
        camera_key,
        sampling,
        cache,
        episodes=wanted,
        progress=progress,
        augmentation=augmentation,
    )
    for ep_idx, indices, emb in stream:
        check_finite_embeddings(emb, ep_idx, dataset.repo_id)
        truth = annotations[int(ep_idx)]
        if np.any(np.asarray(truth.skill_index) == UNKNOWN_SKILL) or len(indices) < 2:
            skipped.append(int(ep_idx))
            continue
        state = torch.from_numpy(states[int(ep_idx)][indices]) if state_keys else None
        out.append(
            LabelledEpisode(
                int(ep_idx), np.asarray(indices), emb.float(), truth, sampled_segments(truth, indices), state
            )
        )
    if skipped:
        log.warning(
            "Skipped %d episode(s) of %s with unlabelled frames or fewer than 2 frames: %s",
            len(skipped),
            dataset.repo_id,
            skipped[:20],
        )
    return out


def split_episodes(episodes: list[int], val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """A seeded train / validation split of episode indices (at least one of each)."""
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}.")
    if len(episodes) < 2:
        raise ValueError(
            f"Need at least 2 labelled episodes to hold one out for validation, got {len(episodes)}; "
            "give a separate validation dataset (val_root) or more episodes."
        )
    rng = np.random.default_rng(seed)
    order = rng.permutation(sorted(episodes)).tolist()
    n_val = min(len(order) - 1, max(1, int(round(val_fraction * len(order)))))
    return sorted(order[n_val:]), sorted(order[:n_val])

"""Inference: per-frame confidence -> keyframes (peaks) -> one skill per segment.

Nothing here sees ground truth. ``f_i = max_s cos(v_i, psi(l_s))`` rises while a subtask progresses
(the monotonic loss trains exactly that) and drops when the next one starts, so keyframes are the peaks
of ``f``. The episode's last frame always closes the last segment: a subtask still running when the
recording stops ends there (this uses only the episode length, unlike the official evaluation, which
appends the ground-truth last keyframe).

Every method (KISA and the baselines) returns a ``Segmentation``, which converts to
``kisa_lerobot.data.annotation.EpisodeAnnotation`` via ``to_annotation``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

UNKNOWN = -1  # same value as kisa_lerobot.data.columns.UNKNOWN_SKILL


@dataclass
class PeakConfig:
    """Peak picking on the confidence curve (``scipy.signal.find_peaks``); choose on validation data.

    distance:    minimum frames between two keyframes (no subtask is shorter than this).
    prominence:  how far a peak must stand above the surrounding valleys, in cosine units; the main
                 knob against spurious keyframes from noise.
    height:      minimum confidence of a peak (``None`` = no floor on the peak itself).
    smoothing:   sigma (frames) of a Gaussian smoothing of ``f`` before peak picking; 0 = off.
    tail:        a last peak closer than this to the end is moved onto the last frame instead of
                 leaving a tiny final segment; ``None`` = ``distance``.
    segment_skill: ``"mean"`` = argmax of the mean similarity over the segment's frames (robust to a
                 single noisy frame, the default); ``"keyframe"`` = argmax at the keyframe itself.
    unknown_floor: a segment whose chosen skill scores (on the ``segment_skill`` statistic) below this
                 cosine is labelled unknown (-1) instead of a likely wrong skill; ``None`` = never.
    """

    distance: int = 5
    prominence: float = 0.05
    height: float | None = None
    smoothing: float = 0.0
    tail: int | None = None
    segment_skill: str = "mean"
    unknown_floor: float | None = None

    def __post_init__(self) -> None:
        if self.distance < 1:
            raise ValueError(f"PeakConfig.distance must be >= 1 frame, got {self.distance}.")
        if self.prominence < 0 or self.smoothing < 0:
            raise ValueError("PeakConfig.prominence and smoothing must be >= 0.")
        if self.segment_skill not in ("mean", "keyframe"):
            raise ValueError(
                f"PeakConfig.segment_skill must be 'mean' or 'keyframe', got {self.segment_skill!r}."
            )

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Segmentation:
    """Result for one episode of ``length`` frames.

    keyframes:       int64 [K] strictly increasing, last == length - 1
    segment_skills:  int64 [K] skill of segment k (frames keyframes[k-1]+1 .. keyframes[k]); -1 = unknown
                     (always -1 for methods that do not name skills, e.g. UVD and KTS)
    frame_confidence: float32 [T] per-frame confidence (KISA: f_i; 0 where a method has none)
    """

    length: int
    keyframes: np.ndarray
    segment_skills: np.ndarray
    frame_confidence: np.ndarray

    def __post_init__(self) -> None:
        kf = np.asarray(self.keyframes, dtype=np.int64)
        if kf.size == 0 or kf[-1] != self.length - 1 or kf[0] < 0 or np.any(np.diff(kf) <= 0):
            raise ValueError(
                f"keyframes {kf.tolist()} must be strictly increasing, >= 0 and end at the last frame "
                f"{self.length - 1}."
            )
        self.keyframes = kf
        self.segment_skills = np.asarray(self.segment_skills, dtype=np.int64)
        if self.segment_skills.shape != kf.shape:
            raise ValueError(f"{kf.size} keyframes but {self.segment_skills.size} segment skills.")
        self.frame_confidence = np.asarray(self.frame_confidence, dtype=np.float32)

    def segment_bounds(self) -> list[tuple[int, int]]:
        starts = np.concatenate([[0], self.keyframes[:-1] + 1])
        return list(zip(starts.tolist(), self.keyframes.tolist(), strict=True))

    def frame_skills(self) -> np.ndarray:
        """int64 [T]: each frame's segment skill (the per-frame prediction for top-1 accuracy)."""
        counts = np.diff(np.concatenate([[-1], self.keyframes]))
        return np.repeat(self.segment_skills, counts)

    def to_annotation(self, episode_index: int):
        """The shared annotation record (``kisa_lerobot.data.annotation.EpisodeAnnotation``)."""
        from kisa_lerobot.data.annotation import EpisodeAnnotation

        return EpisodeAnnotation.from_keyframes(
            episode_index, self.length, self.keyframes, self.segment_skills.tolist(), self.frame_confidence
        )


def _as_float_tensor(name: str, value) -> torch.Tensor:
    t = torch.as_tensor(value).detach().float().cpu()
    if t.ndim != 2:
        raise ValueError(f"{name} must be 2-D, got shape {tuple(t.shape)}.")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} contains NaN or inf; check the embeddings.")
    return t


def confidence_and_skills(v, text) -> tuple[np.ndarray, np.ndarray]:
    """``f`` float64 [T] = max_s cos(v_i, text_s) and ``sim`` float64 [T, S] (cosines)."""
    v, text = _as_float_tensor("v", v), _as_float_tensor("text", text)
    if v.shape[1] != text.shape[1]:
        raise ValueError(f"v has dimension {v.shape[1]} but the text embeddings have {text.shape[1]}.")
    if text.shape[0] == 0:
        raise ValueError("The skill library is empty; give at least one skill text.")
    sim = torch.nn.functional.normalize(v, dim=-1) @ torch.nn.functional.normalize(text, dim=-1).T
    sim = sim.double().numpy()
    return sim.max(axis=1), sim


def find_keyframes(f: np.ndarray, config: PeakConfig) -> np.ndarray:
    """Peaks of the (optionally smoothed) confidence curve, int64 ascending; edges are never peaks."""
    f = np.asarray(f, dtype=np.float64)
    if config.smoothing > 0:
        f = gaussian_filter1d(f, config.smoothing, mode="nearest")
    peaks, _ = find_peaks(f, height=config.height, distance=config.distance, prominence=config.prominence)
    return peaks.astype(np.int64)


def close_keyframes(keyframes: np.ndarray, length: int, tail: int) -> np.ndarray:
    """Make the last frame a keyframe: append ``length - 1``, or move a last peak within ``tail``
    frames of the end onto it."""
    if length < 1:
        raise ValueError(f"An episode needs at least one frame, got length {length}.")
    kf = np.unique(np.asarray(keyframes, dtype=np.int64))
    kf = kf[(kf >= 0) & (kf < length)]
    if kf.size and length - 1 - kf[-1] < tail:
        kf = kf[:-1]
    return np.concatenate([kf, [length - 1]]).astype(np.int64)


def segments_from_keyframes(
    keyframes: np.ndarray,
    sim: np.ndarray,
    length: int,
    unknown_floor: float | None = None,
    segment_skill: str = "mean",
    tail: int = 1,
) -> Segmentation:
    """One skill per segment from the similarity matrix ``sim`` [T, S] (see ``PeakConfig``)."""
    sim = np.asarray(sim, dtype=np.float64)
    if sim.shape[0] != length:
        raise ValueError(f"sim has {sim.shape[0]} frames but the episode has {length}.")
    kf = close_keyframes(keyframes, length, tail)
    starts = np.concatenate([[0], kf[:-1] + 1])
    skills = []
    for s, e in zip(starts.tolist(), kf.tolist(), strict=True):
        stat = sim[s : e + 1].mean(axis=0) if segment_skill == "mean" else sim[e]
        best = int(np.argmax(stat))
        skills.append(best if unknown_floor is None or stat[best] >= unknown_floor else UNKNOWN)
    return Segmentation(length, kf, np.asarray(skills), sim.max(axis=1))


def segment_from_similarity(sim: np.ndarray, config: PeakConfig) -> Segmentation:
    """Peaks of the confidence ``max_s sim`` [T, S] -> keyframes, and one skill per segment."""
    f = sim.max(axis=1)
    tail = config.distance if config.tail is None else config.tail
    return segments_from_keyframes(
        find_keyframes(f, config), sim, len(f), config.unknown_floor, config.segment_skill, tail
    )


def segment_episode(v, text, config: PeakConfig) -> Segmentation:
    """The whole inference for one episode: ``v`` [T, Dt] module outputs, ``text`` [S, Dt] skills."""
    return segment_from_similarity(confidence_and_skills(v, text)[1], config)


@torch.no_grad()
def annotate_embeddings(module: torch.nn.Module, frames, text, config: PeakConfig) -> Segmentation:
    """Frozen frame embeddings [T, Dv] -> ``Segmentation`` in ONE causal forward pass of ``module``."""
    frames = _as_float_tensor("frames", frames)
    if frames.shape[0] < 2:
        raise ValueError(f"An episode needs at least 2 frames to be segmented, got {frames.shape[0]}.")
    was_training = module.training
    module.eval()
    try:
        device = next(module.parameters()).device
        v = module(frames[None].to(device))[0]
    finally:
        module.train(was_training)
    return segment_episode(v, text, config)


def runs_segmentation(labels: np.ndarray, probs: np.ndarray, min_run: int) -> Segmentation:
    """Segments = runs of equal per-frame labels; a run shorter than ``min_run`` joins the one before
    it (the first run joins the next). Confidence = the probability of the frame's label."""
    labels = np.asarray(labels, dtype=np.int64).copy()
    n = len(labels)
    changed = True
    while changed and min_run > 1:
        changed = False
        ends = np.flatnonzero(np.diff(labels)) + 1
        starts, stops = np.r_[0, ends], np.r_[ends, n]
        for a, b in zip(starts, stops, strict=True):
            if b - a < min_run and len(starts) > 1:
                labels[a:b] = labels[a - 1] if a > 0 else labels[b]
                changed = True
                break
    keyframes = np.r_[np.flatnonzero(np.diff(labels)), n - 1]
    return Segmentation(n, keyframes, labels[keyframes], probs[np.arange(n), labels].astype(np.float32))

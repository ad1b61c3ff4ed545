"""Aligning KISA's similarities to an instruction that names its subtasks in order.

Why: a LeRobot episode carries a task string, and in long-horizon data it is often a chain of the
library's skills ("open the drawer, then turn on the green led"). Then the order of the segments is
known and only their boundaries are not; peaks of the confidence curve ignore that and, with a weak
temporal module, label a segment with a skill the instruction never mentions. A semi-Markov Viterbi
over the ordered skills uses it: a segment's score is the sum over its frames of the log-probability
of its skill (a softmax of the cosines at ``temperature``) plus ``duration_weight`` times a
log-normal prior on its length in native frames, fitted per skill on the labelled training episodes.
With ``duration_weight = 0`` only the similarities place the boundaries; with no similarities (all
zero) only the durations do, which is the instruction-only reference the study reports beside KISA.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from kisa_lerobot.cli import UserError
from kisa_lerobot.model.inference import Segmentation

DEFAULT_SEPARATOR = ", then "
MIN_SEGMENTS_FOR_OWN_PRIOR = 2  # fewer training segments of a skill -> the pooled prior
MIN_LOG_STD = 0.05


class TaskNotInLibraryError(UserError, ValueError):
    """An episode's task names a subtask that is not a skill of the library."""


def parse_chain(task: str, aliases: list[list[str]], separator: str = DEFAULT_SEPARATOR) -> list[int]:
    """Library indices of the subtasks ``task`` lists, in order: clauses split on ``separator``, each
    matched (ignoring case and surrounding spaces) to one of ``aliases[s]``, the strings that name
    skill s (its name, text and instructions)."""
    lookup = {a.strip().lower(): s for s, names in enumerate(aliases) for a in names}
    clauses = [c.strip() for c in str(task).split(separator)]
    unknown = [c for c in clauses if c.lower() not in lookup]
    if unknown:
        raise TaskNotInLibraryError(
            f"The task {task!r} (split on {separator!r}) names {unknown}, which are not skills of the "
            f"library {[a[0] for a in aliases]}; annotate without aligning to the task, or give a "
            "library / separator that matches the dataset's task strings."
        )
    return [lookup[c.lower()] for c in clauses]


@dataclass
class DurationPrior:
    """Log-normal segment lengths (native frames) per skill; row s of each list is skill s."""

    log_mean: list[float]
    log_std: list[float]
    count: list[int]

    @classmethod
    def fit(cls, lengths_by_skill: dict[int, list[int]], num_skills: int) -> DurationPrior:
        """From ground-truth segment lengths; skills seen fewer than twice get the pooled fit."""
        seen = [np.asarray(v, float) for v in lengths_by_skill.values() if len(v)]
        if not seen:
            raise ValueError("A duration prior needs at least one labelled segment.")
        pooled = np.log(np.concatenate(seen))
        p_mean, p_std = float(pooled.mean()), max(float(pooled.std()), MIN_LOG_STD)
        mean, std, count = [], [], []
        for s in range(num_skills):
            logs = np.log(np.asarray(lengths_by_skill.get(s, []), float))
            own = logs.size >= MIN_SEGMENTS_FOR_OWN_PRIOR
            mean.append(float(logs.mean()) if own else p_mean)
            std.append(max(float(logs.std()), MIN_LOG_STD) if own else p_std)
            count.append(int(logs.size))
        return cls(mean, std, count)

    @classmethod
    def of_episodes(cls, episodes, num_skills: int) -> DurationPrior:
        """From ``LabelledEpisode``s' native ground-truth segments."""
        lengths: dict[int, list[int]] = {}
        for ep in episodes:
            for seg in ep.truth.segments:
                if seg.skill >= 0:
                    lengths.setdefault(int(seg.skill), []).append(seg.length)
        return cls.fit(lengths, num_skills)

    def log_prob(self, skill: int, lengths: np.ndarray) -> np.ndarray:
        """Normal log-density of ``log(lengths)`` under the skill's fit, up to the constant
        -log(2 pi) / 2 (the same for every segment, so it never changes which split wins)."""
        z = (np.log(np.maximum(lengths, 1)) - self.log_mean[skill]) / self.log_std[skill]
        return -0.5 * z**2 - np.log(self.log_std[skill])


@dataclass
class ChainAlignConfig:
    """``temperature`` of the softmax over the library's cosines; ``duration_weight`` of the prior.
    Chosen on validation episodes (``kisa_lerobot.pipeline.predict.select_chain_alignment``)."""

    temperature: float = 0.1
    duration_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.temperature <= 0 or self.duration_weight < 0:
            raise ValueError(
                f"ChainAlignConfig needs temperature > 0 and duration_weight >= 0, got {self.temperature}, "
                f"{self.duration_weight}."
            )

    def to_dict(self) -> dict:
        return asdict(self)


def align_chain(
    sim: np.ndarray | None,
    order: list[int],
    indices: np.ndarray,
    prior: DurationPrior,
    config: ChainAlignConfig,
    num_skills: int | None = None,
) -> Segmentation:
    """The best split of the sampled frames ``indices`` (native frame numbers, first 0, last = the
    episode's last frame) into ``len(order)`` consecutive segments labelled ``order``; ``sim`` [T', S]
    are the cosines (``None``: durations only, then ``num_skills`` is needed). Returns a
    ``Segmentation`` on the sampled timeline (``to_native`` maps it to frames)."""
    indices = np.asarray(indices, dtype=np.int64)
    n = len(indices)
    k_total = len(order)
    if k_total == 0:
        raise ValueError("An instruction with no subtasks cannot be aligned.")
    if k_total > n:
        raise ValueError(
            f"The instruction names {k_total} subtasks but only {n} frames were sampled; sample more "
            "frames per episode (a larger num_frames or a smaller stride)."
        )
    if sim is None:
        logp = np.zeros((n, int(num_skills or max(order) + 1)))
        confidence = np.zeros(n, np.float32)
    else:
        sim = np.asarray(sim, dtype=np.float64)
        if sim.shape[0] != n:
            raise ValueError(f"sim has {sim.shape[0]} frames but {n} indices were given.")
        logp = torch.log_softmax(torch.from_numpy(sim) / config.temperature, dim=1).numpy()
        confidence = sim.max(axis=1)
    cum = np.vstack([np.zeros((1, logp.shape[1])), np.cumsum(logp, axis=0)])  # cum[b] - cum[a] = a..b-1
    # best[k, b]: score of the first k subtasks covering sampled frames 0..b-1; start[k, b]: where the k-th began
    best = np.full((k_total + 1, n + 1), -np.inf)
    best[0, 0] = 0.0
    start = np.zeros((k_total + 1, n + 1), dtype=np.int64)
    # a segment of sampled frames a..b-1 covers native frames native_before[a] + 1 .. indices[b - 1]
    native_before = np.concatenate([[-1], indices[:-1]])
    for k in range(1, k_total + 1):
        skill = order[k - 1]
        for b in range(k, n - (k_total - k) + 1):
            a = np.arange(k - 1, b)
            score = best[k - 1, a] + cum[b, skill] - cum[a, skill]
            if config.duration_weight > 0:
                score = score + config.duration_weight * prior.log_prob(
                    skill, indices[b - 1] - native_before[a]
                )
            j = int(np.argmax(score))
            best[k, b], start[k, b] = score[j], a[j]
    ends, b = [], n
    for k in range(k_total, 0, -1):
        ends.append(b - 1)
        b = int(start[k, b])
    return Segmentation(n, np.asarray(ends[::-1]), np.asarray(order), confidence)

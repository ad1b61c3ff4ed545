"""What an annotation report shows, as plain data: per episode the annotation, the ground truth
(when there is one), the frames at the keyframes and the metrics; for the dataset the skills used,
the segments a person should check first, and the aggregated metrics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.data.columns import UNKNOWN_SKILL
from kisa_lerobot.data.skill_library import SkillLibrary


@dataclass(frozen=True)
class SegmentRow:
    """One predicted segment with its mean confidence; ``flag`` says why to check it ('' if fine)."""

    episode: int
    position: int
    start: int
    end: int
    skill: int
    name: str
    confidence: float
    flag: str

    @property
    def length(self) -> int:
        return self.end - self.start + 1


@dataclass
class EpisodeView:
    episode_index: int
    task: str
    annotation: EpisodeAnnotation
    truth: EpisodeAnnotation | None
    segments: list[SegmentRow]
    thumbnails: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (frame, uint8 HxWx3)
    metrics: dict[str, float] | None = None


def skill_name(library: SkillLibrary, skill: int) -> str:
    return "unknown" if skill == UNKNOWN_SKILL or skill >= len(library) else library.names[skill]


def segment_confidences(annotation: EpisodeAnnotation) -> list[float]:
    """Mean per-frame confidence of each segment."""
    conf = np.asarray(annotation.confidence, dtype=np.float64)
    return [float(conf[s.start : s.end + 1].mean()) for s in annotation.segments]


def default_threshold(annotations: dict[int, EpisodeAnnotation], quantile: float = 0.1) -> float:
    """The confidence below which a segment is flagged when none is given: the ``quantile`` of the
    segments' mean confidences (the least confident tenth), since confidence scales differ between
    checkpoints. Ground truth (confidence 1 everywhere) flags nothing: the test is strictly below."""
    values = [
        c
        for a in annotations.values()
        for c, seg in zip(segment_confidences(a), a.segments, strict=True)
        if seg.skill != UNKNOWN_SKILL  # flagged anyway
    ]
    return float(np.quantile(values, quantile)) if values else 0.0


def segment_rows(episode: int, annotation: EpisodeAnnotation, library: SkillLibrary, threshold: float):
    rows = []
    for k, (seg, conf) in enumerate(zip(annotation.segments, segment_confidences(annotation), strict=True)):
        if seg.skill == UNKNOWN_SKILL:
            flag = "unknown skill"
        elif conf < threshold:
            flag = f"confidence {conf:.3f} < {threshold:.3f}"
        else:
            flag = ""
        rows.append(
            SegmentRow(episode, k, seg.start, seg.end, seg.skill, skill_name(library, seg.skill), conf, flag)
        )
    return rows


def to_review(episodes: list[EpisodeView]) -> list[SegmentRow]:
    """The flagged segments, unknown ones first, then by rising confidence."""
    flagged = [s for ep in episodes for s in ep.segments if s.flag]
    return sorted(flagged, key=lambda s: (s.skill != UNKNOWN_SKILL, s.confidence, s.episode, s.start))


@dataclass(frozen=True)
class SkillUsage:
    skill: int
    name: str
    segments: int
    frames: int
    mean_length: float
    mean_confidence: float


def skill_usage(episodes: list[EpisodeView], library: SkillLibrary) -> list[SkillUsage]:
    """Per skill that occurs (and 'unknown'), how many segments and frames carry it."""
    out = []
    for skill in [*range(len(library)), UNKNOWN_SKILL]:
        segs = [s for ep in episodes for s in ep.segments if s.skill == skill]
        if not segs:
            continue
        frames = sum(s.length for s in segs)
        conf = sum(s.confidence * s.length for s in segs) / frames
        out.append(SkillUsage(skill, skill_name(library, skill), len(segs), frames, frames / len(segs), conf))
    return out

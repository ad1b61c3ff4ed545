"""The annotation schema: one validated record per episode.

Convention: a *keyframe* is the frame on which a subtask is finished. Segment ``k`` runs from the
frame after keyframe ``k-1`` up to and including keyframe ``k``; the last segment always reaches the
episode's last frame. Every consumer (writer, metrics, policies, annotators) goes through this one
class so that the convention is checked in one place.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kisa_lerobot.cli import UserError
from kisa_lerobot.data.columns import UNKNOWN_SKILL


class AnnotationError(UserError, ValueError):
    """An episode annotation is inconsistent; the message names the episode and the problem."""


@dataclass(frozen=True)
class Segment:
    """Frames ``start..end`` (both inclusive) carry skill ``skill`` (-1 = unknown)."""

    start: int
    end: int
    skill: int

    @property
    def length(self) -> int:
        return self.end - self.start + 1


def _as_int_array(name: str, episode_index: int, values) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise AnnotationError(f"Episode {episode_index}: {name} must be 1-D, got shape {arr.shape}.")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if np.issubdtype(arr.dtype, np.bool_) or not np.all(np.equal(np.mod(arr, 1), 0)):
            raise AnnotationError(f"Episode {episode_index}: {name} must hold integers, got {arr.dtype}.")
    return arr.astype(np.int64)


@dataclass(frozen=True, eq=False)
class EpisodeAnnotation:
    """Keyframes, per-frame skill and confidence, and segments of one episode of ``length`` frames."""

    episode_index: int
    length: int
    keyframes: np.ndarray
    skill_index: np.ndarray
    confidence: np.ndarray
    segments: tuple[Segment, ...]

    def __post_init__(self) -> None:
        ep = self.episode_index
        if not isinstance(self.length, int | np.integer) or self.length <= 0:
            raise AnnotationError(f"Episode {ep}: length must be a positive integer, got {self.length!r}.")
        n = int(self.length)
        object.__setattr__(self, "length", n)
        object.__setattr__(self, "episode_index", int(ep))

        keyframes = _as_int_array("keyframes", ep, self.keyframes)
        if keyframes.size and (keyframes[0] < 0 or keyframes[-1] >= n):
            raise AnnotationError(
                f"Episode {ep}: keyframes {keyframes.tolist()} must lie inside [0, {n}) (the episode has {n} frames)."
            )
        if np.any(np.diff(keyframes) <= 0):
            raise AnnotationError(
                f"Episode {ep}: keyframes {keyframes.tolist()} must be strictly increasing; sort and deduplicate them."
            )

        skill = _as_int_array("skill_index", ep, self.skill_index)
        conf = np.asarray(self.confidence, dtype=np.float32)
        for name, arr in (("skill_index", skill), ("confidence", conf)):
            if arr.shape != (n,):
                raise AnnotationError(
                    f"Episode {ep}: {name} has shape {arr.shape}, expected ({n},) — one value per frame."
                )
        if np.any(skill < UNKNOWN_SKILL):
            raise AnnotationError(
                f"Episode {ep}: skill_index below {UNKNOWN_SKILL} (unknown) is not allowed."
            )
        if not np.all(np.isfinite(conf)):
            raise AnnotationError(f"Episode {ep}: confidence contains NaN or inf.")

        segments = tuple(self.segments)
        if not segments:
            raise AnnotationError(f"Episode {ep}: at least one segment is needed to cover frames 0..{n - 1}.")
        expected_start = 0
        for k, seg in enumerate(segments):
            if not isinstance(seg, Segment):
                raise AnnotationError(f"Episode {ep}: segment {k} is {seg!r}, not a Segment.")
            if seg.start != expected_start or seg.end < seg.start:
                raise AnnotationError(
                    f"Episode {ep}: segment {k} {seg} must start at frame {expected_start} and end at or "
                    "after its start; segments must be contiguous and non-empty."
                )
            if seg.end >= n:
                raise AnnotationError(
                    f"Episode {ep}: segment {k} {seg} ends after the episode's last frame {n - 1}."
                )
            if seg.skill < UNKNOWN_SKILL:
                raise AnnotationError(f"Episode {ep}: segment {k} has skill {seg.skill} (< -1).")
            expected_start = seg.end + 1
        if expected_start != n:
            raise AnnotationError(
                f"Episode {ep}: segments end at frame {expected_start - 1}, but the episode's last frame is "
                f"{n - 1}; extend the last segment."
            )
        for k, seg in enumerate(segments):
            seg_skills = skill[seg.start : seg.end + 1]
            if np.any(seg_skills != seg.skill):
                bad = int(seg.start + np.flatnonzero(seg_skills != seg.skill)[0])
                raise AnnotationError(
                    f"Episode {ep}: frame {bad} has skill_index {int(skill[bad])} but lies in segment {k} "
                    f"with skill {seg.skill}; per-frame skills must equal their segment's skill."
                )
        keyframes.setflags(write=False)
        skill.setflags(write=False)
        conf.setflags(write=False)
        object.__setattr__(self, "keyframes", keyframes)
        object.__setattr__(self, "skill_index", skill)
        object.__setattr__(self, "confidence", conf)
        object.__setattr__(self, "segments", segments)

    # ---- constructors -------------------------------------------------------------------------
    @classmethod
    def from_segments(
        cls,
        episode_index: int,
        length: int,
        segments: Sequence[Segment | tuple[int, int, int]],
        keyframes: Sequence[int] | np.ndarray | None = None,
        confidence: Sequence[float] | np.ndarray | None = None,
    ) -> EpisodeAnnotation:
        """Per-frame skills from the segments; keyframes default to every segment's end frame;
        confidence defaults to 1.0 (ground truth)."""
        segs = tuple(s if isinstance(s, Segment) else Segment(*map(int, s)) for s in segments)
        skill = np.full(int(length), UNKNOWN_SKILL, dtype=np.int64)
        for s in segs:
            if 0 <= s.start <= s.end < length:
                skill[s.start : s.end + 1] = s.skill
        if keyframes is None:
            keyframes = [s.end for s in segs]
        if confidence is None:
            confidence = np.ones(int(length), dtype=np.float32)
        return cls(episode_index, length, np.asarray(keyframes), skill, np.asarray(confidence), segs)

    @classmethod
    def from_keyframes(
        cls,
        episode_index: int,
        length: int,
        keyframes: Sequence[int] | np.ndarray,
        segment_skills: Sequence[int],
        confidence: Sequence[float] | np.ndarray | None = None,
    ) -> EpisodeAnnotation:
        """Segment ``k`` = (keyframe ``k-1`` + 1) .. keyframe ``k``; the last segment is extended to
        ``length - 1``. ``segment_skills`` holds one skill per keyframe."""
        kf = _as_int_array("keyframes", episode_index, keyframes)
        skills = list(segment_skills)
        if len(skills) != len(kf):
            raise AnnotationError(
                f"Episode {episode_index}: {len(kf)} keyframes but {len(skills)} segment skills; "
                "give exactly one skill per keyframe (the subtask finished there)."
            )
        if len(kf) == 0:
            raise AnnotationError(f"Episode {episode_index}: at least one keyframe is needed.")
        segs = []
        start = 0
        for k, (end, s) in enumerate(zip(kf.tolist(), skills, strict=True)):
            end = length - 1 if k == len(kf) - 1 else end
            segs.append(Segment(start, int(end), int(s)))
            start = int(end) + 1
        return cls.from_segments(episode_index, length, segs, keyframes=kf, confidence=confidence)

    # ---- views ----------------------------------------------------------------------------------
    def keyframe_mask(self) -> np.ndarray:
        """bool [T], True on keyframes: the ``keyframe`` column."""
        mask = np.zeros(self.length, dtype=bool)
        mask[self.keyframes] = True
        return mask

    def segment_skills(self) -> np.ndarray:
        return np.array([s.skill for s in self.segments], dtype=np.int64)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EpisodeAnnotation):
            return NotImplemented
        return (
            self.episode_index == other.episode_index
            and self.length == other.length
            and np.array_equal(self.keyframes, other.keyframes)
            and np.array_equal(self.skill_index, other.skill_index)
            and np.array_equal(self.confidence, other.confidence)
            and self.segments == other.segments
        )

    __hash__ = None  # type: ignore[assignment]  # mutable-looking arrays: not hashable

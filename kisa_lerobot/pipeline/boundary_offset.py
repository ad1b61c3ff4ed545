"""A constant boundary offset for an annotator's labels, calibrated on labelled episodes.

Why: KISA scores a subsample of an episode's frames (``num_frames`` of them), so a keyframe lands on a
sampled frame, and its confidence peaks on the sampled frame at or just before the one where the
subtask finishes: its boundaries tend to come a fraction of the sampling stride early. A policy
trained on such labels sees the last frames of a subtask (for the button, the press itself) under the
next skill's label. Moving every boundary by the offset that makes the labels agree best, frame by
frame, with the oracle's on the labelled validation episodes removes that bias without touching the
annotator; per-frame agreement is the figure to calibrate on because the per-frame skill is what a
policy trains on.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from kisa_lerobot.data.annotation import EpisodeAnnotation, Segment


def shift_boundaries(ann: EpisodeAnnotation, shift: int) -> EpisodeAnnotation:
    """``ann`` with every segment end but the last moved ``shift`` frames (later if positive), each
    kept at least one frame after the previous one and before the next; the keyframes are the new
    segment ends (the episode's last frame stays one)."""
    n, segs = ann.length, ann.segments
    ends = [s.end for s in segs[:-1]]
    moved, lo = [], -1
    for k, e in enumerate(ends):
        hi = n - 2 - (len(ends) - 1 - k)  # room for the segments still to come
        lo = min(max(e + shift, lo + 1), hi)
        moved.append(lo)
    starts = [0, *(e + 1 for e in moved)]
    new = [Segment(a, b, s.skill) for a, b, s in zip(starts, [*moved, n - 1], segs, strict=True)]
    return EpisodeAnnotation.from_segments(ann.episode_index, n, new, confidence=ann.confidence)


def frame_agreement(pred: Mapping[int, EpisodeAnnotation], truth: Mapping[int, EpisodeAnnotation]) -> float:
    """Fraction of all frames of ``pred``'s episodes whose skill equals ``truth``'s."""
    if not pred:
        raise ValueError("frame_agreement needs at least one annotated episode.")
    hits = np.concatenate([pred[e].skill_index == truth[e].skill_index for e in pred])
    return float(hits.mean())


def sampling_stride(lengths, num_frames: int) -> int:
    """The largest gap, in native frames, between two of the ``num_frames`` frames an annotator
    samples from episodes of these lengths: the widest a sampled keyframe can miss by."""
    return max(1, math.ceil((max(lengths) - 1) / max(1, num_frames - 1)))


@dataclass(frozen=True)
class BoundaryCalibration:
    """The chosen ``offset`` (frames) and the agreement each tried offset reached."""

    offset: int
    agreement: dict[int, float]

    def to_dict(self) -> dict:
        return {"offset": self.offset, "agreement": {str(k): v for k, v in self.agreement.items()}}


def calibrate_boundary_offset(
    pred: Mapping[int, EpisodeAnnotation], truth: Mapping[int, EpisodeAnnotation], max_shift: int
) -> BoundaryCalibration:
    """The offset in ``-max_shift..max_shift`` whose shifted ``pred`` agrees best with ``truth`` frame
    by frame; a tie goes to the smallest move (0 when no offset helps)."""
    if max_shift < 0:
        raise ValueError(f"max_shift must be >= 0, got {max_shift}.")
    missing = sorted(set(pred) - set(truth))
    if missing:
        raise ValueError(f"Episodes {missing[:5]} have no ground truth to calibrate the boundary offset on.")
    agreement = {
        k: frame_agreement({e: shift_boundaries(a, k) for e, a in pred.items()}, truth)
        for k in range(-max_shift, max_shift + 1)
    }
    best = max(agreement, key=lambda k: (agreement[k], -abs(k), -k))
    return BoundaryCalibration(best, agreement)

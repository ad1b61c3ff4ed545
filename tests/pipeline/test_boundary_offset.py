"""Boundary offset: moving every segment end, and the offset calibrated against the oracle's labels."""

from __future__ import annotations

import numpy as np
import pytest

from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.pipeline.boundary_offset import (
    calibrate_boundary_offset,
    frame_agreement,
    sampling_stride,
    shift_boundaries,
)


def test_boundaries_move_and_never_collide_or_pass_the_last_frame():
    ann = EpisodeAnnotation.from_keyframes(0, 20, [4, 9, 10, 19], [3, 1, 2, 5])
    moved = shift_boundaries(ann, 2)
    assert [(s.start, s.end, s.skill) for s in moved.segments] == [
        (0, 6, 3),
        (7, 11, 1),
        (12, 12, 2),
        (13, 19, 5),
    ]
    assert moved.keyframes.tolist() == [6, 11, 12, 19]
    assert np.array_equal(moved.skill_index[5:8], [3, 3, 1])  # the frames the shift hands back to skill 3
    crowded = shift_boundaries(EpisodeAnnotation.from_keyframes(0, 6, [2, 3, 4, 5], [0, 1, 2, 3]), 3)
    assert [s.end for s in crowded.segments] == [2, 3, 4, 5]  # no room: each keeps one frame
    earlier = shift_boundaries(ann, -5)
    assert earlier.keyframes.tolist() == [0, 4, 5, 19]  # clamped at the start, one frame a segment
    assert shift_boundaries(ann, 0) == ann


def _episodes(keyframes_by_episode, length=40):
    return {
        e: EpisodeAnnotation.from_keyframes(e, length, [*kf, length - 1], list(range(len(kf) + 1)))
        for e, kf in keyframes_by_episode.items()
    }


def test_calibration_finds_the_offset_that_cancels_an_early_annotator():
    truth = _episodes({0: [9, 24], 1: [14, 30], 2: [5, 20]})
    early = {e: shift_boundaries(a, -3) for e, a in truth.items()}  # every boundary 3 frames early
    cal = calibrate_boundary_offset(early, truth, max_shift=4)
    assert cal.offset == 3 and cal.agreement[3] == 1.0
    assert set(cal.agreement) == set(range(-4, 5)) and cal.agreement[0] < 1.0
    assert frame_agreement(early, truth) == cal.agreement[0]
    assert calibrate_boundary_offset(truth, truth, max_shift=4).offset == 0
    assert calibrate_boundary_offset(early, truth, max_shift=2).offset == 2  # the best within reach
    with pytest.raises(ValueError, match="no ground truth"):
        calibrate_boundary_offset({**early, 7: early[0]}, truth, max_shift=1)


def test_sampling_stride_is_the_widest_gap_between_sampled_frames():
    assert sampling_stride([203, 150], num_frames=50) == 5  # 202 frames over 49 gaps
    assert sampling_stride([50], num_frames=50) == 1

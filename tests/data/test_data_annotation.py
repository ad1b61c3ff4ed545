import numpy as np
import pytest

from kisa_lerobot.data.annotation import AnnotationError, EpisodeAnnotation, Segment


def test_from_segments_fills_per_frame_skill_and_default_keyframes():
    ann = EpisodeAnnotation.from_segments(4, 10, [(0, 2, 1), (3, 6, -1), (7, 9, 0)])
    assert ann.skill_index.tolist() == [1, 1, 1, -1, -1, -1, -1, 0, 0, 0]
    assert ann.keyframes.tolist() == [2, 6, 9]  # a keyframe is where a subtask is finished
    assert ann.confidence.dtype == np.float32 and np.all(ann.confidence == 1.0)
    assert ann.keyframe_mask().tolist() == [False, False, True] + [False] * 3 + [True, False, False, True]
    assert ann.segments[1] == Segment(3, 6, -1) and ann.segments[1].length == 4


def test_from_keyframes_extends_last_segment():
    ann = EpisodeAnnotation.from_keyframes(0, 12, [3, 7, 9], [2, 0, 1], confidence=np.linspace(0, 1, 12))
    assert ann.segments == (Segment(0, 3, 2), Segment(4, 7, 0), Segment(8, 11, 1))
    assert ann.keyframes.tolist() == [3, 7, 9]
    assert ann.segment_skills().tolist() == [2, 0, 1]
    assert ann.confidence[-1] == np.float32(1.0)


def test_arrays_are_read_only_and_equality_is_by_value():
    a = EpisodeAnnotation.from_keyframes(0, 6, [2, 5], [0, 1])
    b = EpisodeAnnotation.from_segments(0, 6, [Segment(0, 2, 0), Segment(3, 5, 1)])
    assert a == b
    with pytest.raises(ValueError):
        a.skill_index[0] = 3
    assert a != EpisodeAnnotation.from_keyframes(0, 6, [2, 5], [0, 2])


def _valid(**kw):
    base = dict(
        episode_index=7,
        length=6,
        keyframes=np.array([2, 5]),
        skill_index=np.array([0, 0, 0, 1, 1, 1]),
        confidence=np.ones(6, np.float32),
        segments=(Segment(0, 2, 0), Segment(3, 5, 1)),
    )
    base.update(kw)
    return EpisodeAnnotation(**base)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"keyframes": np.array([5, 2])}, "strictly increasing"),
        ({"keyframes": np.array([2, 2])}, "strictly increasing"),
        ({"keyframes": np.array([2, 6])}, r"inside \[0, 6\)"),
        ({"keyframes": np.array([-1, 2])}, "inside"),
        ({"keyframes": np.array([0.5, 2.0])}, "integers"),
        ({"skill_index": np.array([0, 0, 0, 1, 1])}, "skill_index has shape"),
        ({"confidence": np.ones(7)}, "confidence has shape"),
        ({"confidence": np.array([1, 1, np.nan, 1, 1, 1.0])}, "NaN"),
        ({"segments": (Segment(0, 2, 0), Segment(4, 5, 1))}, "contiguous"),
        ({"segments": (Segment(0, 3, 0), Segment(3, 5, 1))}, "contiguous"),
        ({"segments": (Segment(0, 2, 0), Segment(3, 4, 1))}, "extend the last segment"),
        ({"segments": (Segment(0, 2, 0), Segment(3, 6, 1))}, "ends after"),
        ({"segments": ()}, "at least one segment"),
        ({"segments": (Segment(0, 2, 0), Segment(3, 5, 2))}, "frame 3 has skill_index 1"),
        (
            {
                "skill_index": np.array([0, 0, 0, -2, -2, -2]),
                "segments": (Segment(0, 2, 0), Segment(3, 5, -2)),
            },
            "-1",
        ),
        ({"length": 0}, "positive"),
    ],
)
def test_invalid_annotations_raise(kw, match):
    with pytest.raises(AnnotationError, match=match) as info:
        _valid(**kw)
    if "length" not in kw:
        assert "Episode 7" in str(info.value)


def test_from_keyframes_needs_one_skill_per_keyframe():
    with pytest.raises(AnnotationError, match="one skill per keyframe"):
        EpisodeAnnotation.from_keyframes(0, 10, [3, 9], [1])
    with pytest.raises(AnnotationError, match="at least one keyframe"):
        EpisodeAnnotation.from_keyframes(0, 10, [], [])

"""Reading ground truth from datasets labelled by other tools: subtask rows only, or columns only."""

import numpy as np
import pytest

from kisa_lerobot.data.annotation import EpisodeAnnotation, Segment
from kisa_lerobot.data.columns import ANNOTATION_FEATURES, KEYFRAME, SKILL_CONFIDENCE, SKILL_INDEX
from kisa_lerobot.data.dataset_io import open_dataset
from kisa_lerobot.data.ground_truth import NoAnnotationsError, read_annotations, read_skill_library

FPS = 10


def _row(content, t, style="subtask"):
    return {
        "role": "assistant",
        "content": content,
        "style": style,
        "timestamp": t,
        "camera": None,
        "tool_calls": None,
    }


def _with_language(dataset, rows_by_ep, out):
    """A copy labelled the way LeRobot's own tools write subtasks (dataset_tools.add_features)."""
    from lerobot.datasets.dataset_tools import add_features
    from lerobot.datasets.language import LANGUAGE_PERSISTENT, language_feature_info

    add_features(
        dataset,
        {
            LANGUAGE_PERSISTENT: (
                lambda row, ep, fr: rows_by_ep[int(ep)],
                language_feature_info()[LANGUAGE_PERSISTENT],
            )
        },
        output_dir=out,
        repo_id="local/labelled",
    )
    return open_dataset(root=out)


def test_subtask_rows_only(synthetic, tmp_path):
    dataset, truth, library, _ = synthetic
    rows, expected = {}, {}
    for e, gt in truth.items():
        s0, s1, s2 = gt.segments
        # timestamps computed as frame / fps in float64 (not the stored float32): snapped to frames
        rows[e] = [
            _row(library.names[s0.skill], s0.start / FPS),  # by name
            _row("a plan that is not a subtask", 0.0, style="plan"),
            _row(library.texts[s1.skill], s1.start / FPS),  # by instruction
            _row(None, s2.start / FPS),  # unknown
        ]
        expected[e] = EpisodeAnnotation.from_segments(
            e, gt.length, [s0, s1, Segment(s2.start, s2.end, -1)], keyframes=[s0.end, s1.end]
        )
    # episode 2 starts unlabelled: its first row is at the second segment
    rows[2] = rows[2][1:]
    g = truth[2].segments
    expected[2] = EpisodeAnnotation.from_segments(
        2,
        truth[2].length,
        [Segment(0, g[0].end, -1), g[1], Segment(g[2].start, g[2].end, -1)],
        keyframes=[g[1].end],
    )
    labelled = _with_language(dataset, rows, tmp_path / "labelled")
    assert read_annotations(labelled, library=library) == expected
    # without our meta/skills.json the library must be given
    with pytest.raises(FileNotFoundError, match="meta/skills.json does not exist"):
        read_annotations(labelled)


def test_subtask_not_in_library(synthetic, tmp_path):
    dataset, truth, library, _ = synthetic
    rows = {e: [_row("juggle three balls", 0.0)] for e in truth}
    labelled = _with_language(dataset, rows, tmp_path / "labelled")
    with pytest.raises(NoAnnotationsError, match="'juggle three balls' is not a skill"):
        read_annotations(labelled, library=library)


def test_columns_only(synthetic, tmp_path):
    """Columns without subtask rows: segments split at skill changes and after keyframes."""
    from lerobot.datasets.dataset_tools import add_features

    dataset, truth, library, _ = synthetic
    order = [truth[e] for e in sorted(truth)]
    values = {
        KEYFRAME: np.concatenate([a.keyframe_mask() for a in order]),
        SKILL_INDEX: np.concatenate([a.skill_index for a in order]),
        SKILL_CONFIDENCE: np.concatenate([a.confidence for a in order]),
    }
    out = tmp_path / "columns"
    add_features(
        dataset, {k: (v, ANNOTATION_FEATURES[k]) for k, v in values.items()}, output_dir=out, repo_id="l/c"
    )
    assert read_annotations(open_dataset(root=out)) == truth


def test_dataset_without_annotations(synthetic):
    dataset, _, _, root = synthetic
    with pytest.raises(NoAnnotationsError, match="carries no annotations"):
        read_annotations(dataset)
    with pytest.raises(FileNotFoundError, match="not written by kisa-lerobot"):
        read_skill_library(root)

"""What LeRobot 0.7 adds for subtask annotations, read from an annotated dataset by LeRobot itself:
the score sidecar (`scores/kisa.parquet`) and the subtask training recipe's rendered messages.
On LeRobot 0.6 (CI's second run) only the absence of the score is checked."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kisa_lerobot.data import open_dataset
from kisa_lerobot.data.scores import (
    CONFIDENCE_SIGNAL,
    KEYFRAME_SIGNAL,
    PROGRESS_SIGNAL,
    SKILL_SIGNAL,
    cumulative_confidence,
)
from kisa_lerobot.lerobot_compat import SCORES_AVAILABLE

needs_07 = pytest.mark.skipif(not SCORES_AVAILABLE, reason="LeRobot 0.6 has no scores or recipes")


def test_cumulative_confidence_never_decreases():
    c = np.array([0.5, -0.2, 0.25, 1.0], dtype=np.float32)
    assert cumulative_confidence(c).tolist() == [0.5, 0.5, 0.75, 1.75]


def test_no_score_without_lerobot_07(annotated_root):
    if SCORES_AVAILABLE:
        pytest.skip("LeRobot 0.7 writes the score")
    assert not (Path(annotated_root) / "scores").exists()


@needs_07
def test_annotated_copy_carries_the_annotation_as_a_lerobot_score(synthetic, annotated_root):
    from lerobot.datasets import list_scores, load_episode_scores, load_scores_info
    from lerobot.rewards.scoring import load_signal_descriptors

    _, truth, library, _ = synthetic
    # a score belongs to the repo_id it was written for (the copy's: conftest's repo_id)
    ds = open_dataset("local/synthetic_annotated", root=annotated_root)
    assert list_scores(ds) == ["kisa"]
    assert sorted(p.name for p in (Path(annotated_root) / "scores").iterdir()) == ["kisa.parquet"]
    for ep, ann in truth.items():
        got = load_episode_scores(ds, "kisa", ep)
        assert got[KEYFRAME_SIGNAL].astype(bool).tolist() == ann.keyframe_mask().tolist()
        assert got[SKILL_SIGNAL].astype(int).tolist() == ann.skill_index.tolist()
        np.testing.assert_allclose(got[CONFIDENCE_SIGNAL], ann.confidence, rtol=0, atol=1e-6)
        np.testing.assert_allclose(got[PROGRESS_SIGNAL], cumulative_confidence(ann.confidence), atol=1e-5)
    descriptors = load_signal_descriptors(ds, "kisa")
    assert descriptors[PROGRESS_SIGNAL].greater_is_better is True  # what RA-BC requires
    assert descriptors[SKILL_SIGNAL].labels == tuple(library.names)
    assert load_scores_info(ds, "kisa")["provenance"]["annotator"] == "ground_truth"


@needs_07
def test_lerobots_subtask_recipe_renders_our_rows(synthetic, annotated_root):
    """LeRobot's own subtask recipe (configs/recipes/subtask.yaml), rendered at sampled frames of the
    annotated copy: the high level's target and the low level's instruction are the annotated
    segment's skill text, and the high level is asked with the episode's task."""
    import lerobot
    from lerobot.datasets import render_sample
    from lerobot.datasets.language import LANGUAGE_PERSISTENT
    from lerobot.datasets.recipe import load_recipe

    _, truth, library, _ = synthetic
    recipe = load_recipe(Path(lerobot.__file__).parent / "configs" / "recipes" / "subtask.yaml")
    ds = open_dataset(root=annotated_root)
    rng = np.random.default_rng(0)
    seen = set()
    for ep, ann in truth.items():
        lo = int(ds.meta.episodes[ep]["dataset_from_index"])
        for frame in rng.choice(ann.length, size=6, replace=False):
            item = ds.hf_dataset[lo + int(frame)]
            expected = library.texts[int(ann.skill_index[frame])]
            task = ds.meta.tasks.index[int(item["task_index"])]
            for sample_idx in range(12):  # the recipe's blend picks a branch per sample index
                out = render_sample(
                    recipe=recipe,
                    persistent=item[LANGUAGE_PERSISTENT],
                    events=[],
                    t=float(item["timestamp"]),
                    sample_idx=sample_idx,
                    task=task,
                )
                messages, streams = out["messages_rendered"], out["message_streams"]
                if streams[0] == "high_level":
                    assert [m["content"] for m in messages] == [task, expected]
                    assert out["target_message_indices"] == [1]
                else:
                    assert streams == ["low_level"] and messages[0]["content"] == expected
                seen.add(streams[0])
    assert seen == {"high_level", "low_level"}

"""kisa-train --unlabeled_root: the offline refiner self-trains on its confident pseudo-labels of
unlabelled episodes; the confidence threshold comes from the labelled validation split, and the
unlabelled episodes' own label columns are never read."""

from __future__ import annotations

from dataclasses import replace
from itertools import pairwise

import numpy as np
import pytest
import torch
from pipeline_helpers import small_train_config

from kisa_lerobot.cli import ConfigError
from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.metrics import selection_score
from kisa_lerobot.model.refiner import RefinerConfig
from kisa_lerobot.pipeline.predict import prediction_metrics, to_native
from kisa_lerobot.pipeline.self_training import (
    SelfTrainingConfig,
    _segment,
    confidence_threshold,
    pseudo_label,
)
from kisa_lerobot.pipeline.training import prepare_training_data, run_training, summarize

SMALL_REFINER = RefinerConfig(
    num_layers=1, num_heads=2, width=32, steps=60, val_every=20, patience=2, state_windows=[]
)


@pytest.fixture(scope="module")
def unlabelled(tmp_path_factory):
    """(plain root, root of the same episodes carrying wrong label columns): 8 other synthetic episodes."""
    from kisa_lerobot.data import make_synthetic_dataset, write_annotated_dataset
    from kisa_lerobot.data.writer import default_provenance

    root = tmp_path_factory.mktemp("unlabelled")
    source, truth, library = make_synthetic_dataset(
        root / "plain", num_episodes=8, segment_lengths=None, use_videos=False, seed=11, image_size=(48, 48)
    )
    wrong = {  # every segment relabelled with the next skill: labels a reader must not trust
        e: EpisodeAnnotation.from_segments(
            e, a.length, [(s.start, s.end, (s.skill + 1) % len(library)) for s in a.segments]
        )
        for e, a in truth.items()
    }
    mislabelled = write_annotated_dataset(
        source, wrong, library, root / "mislabelled", provenance=default_provenance(annotator="ground_truth")
    )
    return root / "plain", mislabelled


def _config(labelled, tmp_path, name, **kw):
    cfg = small_train_config(
        labelled[3], tmp_path / name, tmp_path / "cache", steps=20, refiner=SMALL_REFINER
    )
    return replace(cfg, **kw)


def test_self_training_uses_confident_pseudo_labels_and_never_the_unlabelled_labels(
    labelled, unlabelled, vision, text, tmp_path
):
    plain, mislabelled = unlabelled
    st = SelfTrainingConfig(rounds=2, min_score=0.5)
    a = run_training(
        _config(labelled, tmp_path, "a", unlabeled_root=str(plain), self_training=st), vision, text
    )
    doc = a.checkpoint.refiner["train"]["self_training"]
    assert doc["unlabelled_episodes"] == 8 and a.checkpoint.train["unlabelled_episodes"] == 8
    first = doc["rounds"][1]
    assert first["threshold"] is not None and 0 < first["pseudo_episodes"] <= 8
    # a round is kept only when it beats the one before it on validation
    for before, after in pairwise(doc["rounds"]):
        if after.get("kept"):
            assert after["val_score"] > before["val_score"]
    assert "self-training on 8 unlabelled episodes" in summarize(a)
    # the same episodes with wrong label columns: the same refiner, weight for weight
    b = run_training(
        _config(labelled, tmp_path, "b", unlabeled_root=str(mislabelled), self_training=st), vision, text
    )
    assert b.checkpoint.refiner["train"]["self_training"]["rounds"] == doc["rounds"]
    for k, v in a.checkpoint.refiner_state_dict.items():
        assert torch.equal(v, b.checkpoint.refiner_state_dict[k]), k


def test_threshold_is_chosen_on_validation_and_filters_pseudo_labels(
    labelled, unlabelled, vision, text, tmp_path
):
    from kisa_lerobot.pipeline.refinement import fit_refiner

    cfg = _config(labelled, tmp_path, "c", unlabeled_root=str(unlabelled[0]))
    data = prepare_training_data(cfg, vision, text)
    fitted = fit_refiner(data.train, data.val, len(data.library), SMALL_REFINER, progress=False)
    scored = []
    for e in data.val:
        seg, conf = _segment(fitted, e)
        scored.append(
            (conf, selection_score(prediction_metrics(to_native(seg, e.indices, e.length), e.truth, True)))
        )
    for min_score in (0.3, 0.8, 1.0):
        t = confidence_threshold(fitted, data.val, min_score)
        above = [s for c, s in scored if c >= t]
        if np.isfinite(t):  # the episodes at or above it meet the score; one step lower would not
            assert np.mean(above) >= min_score
            below = [c for c, _ in scored if c < t]
            if below:
                assert np.mean([s for c, s in scored if c >= max(below)]) < min_score
        else:
            assert max(s for c, s in sorted(scored)[-1:]) < min_score
    confs = sorted(_segment(fitted, e)[1] for e in data.unlabelled)
    kept = pseudo_label(fitted, data.unlabelled, confs[len(confs) // 2])
    assert len(kept) == len(confs) - len(confs) // 2
    for e in kept:  # the pseudo-label is the refiner's own segmentation on the native frames
        assert e.truth == to_native(_segment(fitted, e)[0], e.indices, e.length).to_annotation(
            e.episode_index
        )
    assert pseudo_label(fitted, data.unlabelled, float("inf")) == []


def test_unlabelled_episodes_need_the_refiner(labelled, unlabelled, vision, text, tmp_path):
    cfg = _config(
        labelled, tmp_path, "d", unlabeled_root=str(unlabelled[0]), refiner=RefinerConfig(enabled=False)
    )
    with pytest.raises(ConfigError, match="needs --refiner.enabled=true"):
        run_training(cfg, vision, text)


def test_task_source_labels_chained_episodes_by_the_aligned_annotator(
    labelled, unlabelled, vision, text, tmp_path
):
    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.data.dataset_io import episode_task
    from kisa_lerobot.model.chain_alignment import parse_chain

    st = SelfTrainingConfig(rounds=2, source="task")  # the default bar: halfway to a perfect score
    cfg = _config(labelled, tmp_path, "e", unlabeled_root=str(unlabelled[0]), self_training=st)
    data = prepare_training_data(cfg, vision, text)
    result = run_training(cfg, vision, text)
    doc = result.checkpoint.refiner["train"]["self_training"]
    assert doc["source"] == "task" and doc["rounds"][1]["task_labelled"] == 8
    assert len(doc["rounds"]) == 2  # every episode lists its subtasks: no second round to run
    assert doc["rounds"][1]["min_score"] == pytest.approx((1 + doc["rounds"][0]["val_score"]) / 2)
    # each task-aligned label is the episode's own chain, in order, placed by the alignment
    from kisa_lerobot.pipeline.self_training import task_aligned_labels

    given = task_aligned_labels(
        result.module, data.text_embeddings, result.checkpoint, data.unlabelled, ", then "
    )
    ds = open_dataset(None, root=unlabelled[0])
    for e in given:
        order = parse_chain(episode_task(ds, e.episode_index), data.library.aliases())
        assert [s.skill for s in e.truth.segments] == order
    with pytest.raises(ConfigError, match="source='vlm' is not one of"):
        SelfTrainingConfig(source="vlm")


def test_pseudo_labels_can_teach_names_without_boundaries(labelled, unlabelled, vision, text, tmp_path):
    """With pseudo_boundaries=false a pseudo-labelled episode adds only the skill cross-entropy: the
    keyframe loss of a batch of them is zero, and of a mixed batch it is the labelled episodes'."""
    import torch.nn.functional as F

    from kisa_lerobot.model.batch import episode_batch
    from kisa_lerobot.model.refiner import refiner_temporal_config, split_outputs
    from kisa_lerobot.model.temporal import TemporalModule
    from kisa_lerobot.pipeline.refinement import fit_refiner, refiner_loss

    cfg = _config(labelled, tmp_path, "f", unlabeled_root=str(unlabelled[0]))
    data = prepare_training_data(cfg, vision, text)
    fitted = fit_refiner(data.train, data.val, len(data.library), SMALL_REFINER, progress=False)
    pseudo = pseudo_label(fitted, data.unlabelled, -float("inf"))
    assert pseudo and not any(e.boundaries for e in pseudo) and all(e.boundaries for e in data.train)
    torch.manual_seed(0)
    dim = int(data.train[0].inputs.shape[1])
    module = TemporalModule(refiner_temporal_config(SMALL_REFINER, dim, 0, len(data.library))).eval()
    batch = episode_batch(pseudo[:3])
    skills, _ = split_outputs(module(batch.frames, batch.padding_mask))
    ce = F.cross_entropy(skills.flatten(0, 1), batch.skill_index.flatten(), ignore_index=-1)
    names_only = refiner_loss(module, batch, SMALL_REFINER, torch.tensor([False] * 3))
    assert torch.allclose(names_only, ce) and refiner_loss(module, batch, SMALL_REFINER) > ce
    st = SelfTrainingConfig(rounds=1, min_score=0.5, pseudo_boundaries=True)
    result = run_training(
        _config(labelled, tmp_path, "g", unlabeled_root=str(unlabelled[0]), self_training=st), vision, text
    )
    assert result.checkpoint.refiner["train"]["self_training"]["pseudo_boundaries"] is True

"""kisa-annotate --align_to_task: segments follow the skills each episode's task names, in order."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from kisa_lerobot.data import iter_episodes, open_dataset, read_annotations, read_skills_metadata
from kisa_lerobot.model.chain_alignment import (
    ChainAlignConfig,
    DurationPrior,
    TaskNotInLibraryError,
    parse_chain,
)
from kisa_lerobot.pipeline.annotate_job import AnnotateConfig, run
from kisa_lerobot.pipeline.annotator import KisaAnnotator
from kisa_lerobot.pipeline.checkpoint import CheckpointError, load_checkpoint
from kisa_lerobot.pipeline.training import summarize


def _annotate(ckpt_dir, source, out, **kw):
    """kisa-annotate's ``run``; returns the written dataset, opened."""
    return open_dataset(
        root=run(
            AnnotateConfig(
                checkpoint=str(ckpt_dir),
                root=str(source.root),
                new_root=str(out),
                device="cpu",
                **kw,
            )
        )
    )


def _top1(pred, truth):
    hits = sum(int((pred[e].skill_index == truth[e].skill_index).sum()) for e in truth)
    return hits / sum(truth[e].length for e in truth)


def test_training_stores_a_duration_prior_and_parameters_chosen_on_validation(trained):
    ckpt_dir, result, _ = trained
    ckpt = load_checkpoint(ckpt_dir)
    prior, config = ckpt.chain_aligner()
    assert isinstance(prior, DurationPrior) and isinstance(config, ChainAlignConfig)
    assert len(prior.log_mean) == len(ckpt.library) and sum(prior.count) > 0
    selection = ckpt.chain_alignment["selection"]
    assert config.temperature in selection["grid"]["temperatures"]
    assert config.duration_weight in selection["grid"]["duration_weights"]
    assert selection["val_episodes"] == result.checkpoint.train["val_episodes"]
    assert 0.0 <= selection["val_top1"] <= 1.0
    assert f"temperature={config.temperature}, duration_weight={config.duration_weight}" in summarize(result)


def test_aligned_segments_name_the_task_s_skills_in_order(trained, labelled, tmp_path):
    ckpt_dir, result, _ = trained
    source, truth, library = labelled[:3]
    peaks = read_annotations(_annotate(ckpt_dir, source, tmp_path / "peaks"))
    out = _annotate(ckpt_dir, source, tmp_path / "aligned", align_to_task=True)
    aligned = read_annotations(out)
    for e, ann in aligned.items():
        task = source.meta.episodes[e]["tasks"][0]
        assert [s.skill for s in ann.segments] == parse_chain(task, library.aliases())
        assert ann.segments[-1].end == truth[e].length - 1
        assert [s.skill for s in ann.segments] == [s.skill for s in truth[e].segments]
    # knowing the order leaves only the boundaries to place: better labels than the peaks' on this data
    assert _top1(aligned, truth) > _top1(peaks, truth)
    # the quick-usage API aligns the decoded frames of an episode the same way
    annotator = KisaAnnotator.from_pretrained(ckpt_dir, device="cpu")
    ep1 = next(iter_episodes(source, "observation.images.top", episodes=[1]))
    video = annotator.annotate_video(ep1.frames, task=source.meta.episodes[1]["tasks"][0])
    assert np.array_equal(video.keyframes, aligned[1].keyframes)
    assert np.array_equal(video.frame_skills, aligned[1].skill_index)
    params = read_skills_metadata(out.root)["provenance"]["parameters"]
    assert params["align_to_task"] is True
    assert params["chain_alignment"] == result.checkpoint.chain_alignment["config"]


def test_a_task_that_is_not_a_chain_of_library_skills_fails_before_writing(trained, labelled, tmp_path):
    ckpt_dir, _, _ = trained
    out = tmp_path / "out"
    with pytest.raises(TaskNotInLibraryError, match=r"Episode 0 of .*split on ' and then '"):
        _annotate(ckpt_dir, labelled[0], out, align_to_task=True, task_separator=" and then ")
    assert not out.exists()


def test_a_checkpoint_without_a_duration_prior_is_refused_for_alignment(trained, labelled, tmp_path):
    ckpt_dir, _, _ = trained
    old = tmp_path / "old_ckpt"
    shutil.copytree(ckpt_dir, old)
    doc = json.loads((old / "config.json").read_text())
    del doc["chain_alignment"]  # as written before kisa-train fitted one
    (old / "config.json").write_text(json.dumps(doc))
    out = tmp_path / "out"
    with pytest.raises(CheckpointError, match="no chain-alignment prior.*retrain"):
        _annotate(old, labelled[0], out, align_to_task=True)
    assert not out.exists()
    assert read_annotations(_annotate(old, labelled[0], out))  # without alignment it still annotates
    assert np.isfinite(load_checkpoint(old).peak.prominence)

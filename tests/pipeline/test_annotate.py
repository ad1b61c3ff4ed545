"""kisa-annotate end to end: dataset in -> annotated LeRobot dataset out, read back as ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from kisa_lerobot.data import iter_episodes, open_dataset, read_annotations, read_skills_metadata
from kisa_lerobot.data.columns import KEYFRAME, SKILL_CONFIDENCE, SKILL_INDEX
from kisa_lerobot.pipeline.annotate_job import AnnotateConfig, run
from kisa_lerobot.pipeline.annotator import KisaAnnotator


def test_annotate_dataset_end_to_end(trained, labelled, tmp_path):
    ckpt_dir, result, _ = trained
    source = labelled[0]
    out = run(
        AnnotateConfig(
            checkpoint=str(ckpt_dir),
            root=str(source.root),
            new_root=str(tmp_path / "out"),
            device="cpu",
        )
    )
    ds = open_dataset(root=out)  # LeRobotDataset loads it
    assert {KEYFRAME, SKILL_INDEX, SKILL_CONFIDENCE} <= set(ds.meta.features)
    item = ds[0]
    assert "language_persistent" in ds.meta.features and item[SKILL_INDEX].numel() == 1
    back = read_annotations(ds)
    assert sorted(back) == list(range(source.meta.total_episodes))
    n_skills = len(result.checkpoint.library)
    for ep, ann in back.items():
        n = int(source.meta.episodes[ep]["length"])
        assert ann.length == n
        assert ann.keyframes.size >= 1 and 0 <= ann.keyframes.min() and ann.keyframes.max() == n - 1
        assert ann.segments[-1].end == n - 1  # the last frame closes the last segment
        assert np.all((ann.skill_index >= 0) & (ann.skill_index < n_skills))
        assert np.all(np.isfinite(ann.confidence)) and ann.confidence.max() <= 1.0 + 1e-6
    prov = read_skills_metadata(out)["provenance"]
    assert prov["annotator"] == "kisa" and prov["checkpoint_sha256"] == result.checkpoint.sha256
    assert prov["parameters"]["peak"] == result.checkpoint.peak.to_dict()
    assert prov["annotator_version"]

    # the quick-usage API gives the same result on the decoded frames of an episode
    annotator = KisaAnnotator.from_pretrained(ckpt_dir, device="cpu")
    ep1 = next(iter_episodes(source, "observation.images.top", episodes=[1]))
    video = annotator.annotate_video(ep1.frames, annotator.library)
    assert np.array_equal(video.keyframes, back[1].keyframes)
    assert np.array_equal(video.frame_skills, back[1].skill_index)
    assert video.similarity.shape == (ep1.length, n_skills) and video.describe()


def test_annotation_is_streamed_one_episode_at_a_time(trained, labelled):
    ckpt_dir, _, _ = trained
    annotator = KisaAnnotator.from_pretrained(ckpt_dir, device="cpu")
    stream = annotator.annotate_episodes(labelled[0], progress=False)
    first_index, first = next(stream)  # available before later episodes are decoded
    assert first_index == 0 and first.length == int(labelled[0].meta.episodes[0]["length"])
    assert len(list(stream)) == labelled[0].meta.total_episodes - 1


def test_annotate_selected_episodes_with_lerobot_edit_dataset_flags(trained, labelled, tmp_path, capsys):
    from kisa_lerobot.commands.annotate import main

    ckpt_dir, _, _ = trained
    source = labelled[0]  # no annotation columns: the episodes left out come out unknown
    out = tmp_path / "some"
    main([f"--checkpoint={ckpt_dir}", f"--root={source.root}", f"--new_root={out}", "--episodes=[2,1]"])
    assert f"annotated dataset: {out}" in capsys.readouterr().out
    back = read_annotations(open_dataset(root=out))
    assert sorted(back) == list(range(source.meta.total_episodes))
    for ep, ann in back.items():
        if ep in (1, 2):
            assert ann.keyframes.size >= 1 and np.all(ann.skill_index >= 0)
        else:
            assert ann.keyframes.size == 0 and np.all(ann.skill_index == -1) and len(ann.segments) == 1
    assert read_skills_metadata(out)["provenance"]["parameters"]["episodes"] == [1, 2]
    with pytest.raises(SystemExit):
        main(
            [
                f"--checkpoint={ckpt_dir}",
                f"--root={source.root}",
                f"--new_root={tmp_path / 'x'}",
                "--episodes=[99]",
            ]
        )
    assert "Episodes [99] are not in" in capsys.readouterr().err

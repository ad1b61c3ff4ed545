import json
import shutil

import numpy as np
import pytest
from data_helpers import mixed_annotations, tree_checksums

from kisa_lerobot.data.annotation import AnnotationError, EpisodeAnnotation
from kisa_lerobot.data.columns import KEYFRAME, SKILL_CONFIDENCE, SKILL_INDEX, SKILLS_META_FILE
from kisa_lerobot.data.dataset_io import open_dataset
from kisa_lerobot.data.ground_truth import read_annotations, read_skill_library
from kisa_lerobot.data.skill_library import SkillLibrary
from kisa_lerobot.data.writer import AnnotationMismatchError, write_annotated_dataset


def _episode_rows(ds, ep):
    lo, hi = int(ds.meta.episodes[ep]["dataset_from_index"]), int(ds.meta.episodes[ep]["dataset_to_index"])
    return lo, hi


def test_round_trip_ground_truth(synthetic, annotated_root):
    _, truth, library, _ = synthetic
    out = open_dataset(root=annotated_root)
    back = read_annotations(out)
    assert back.keys() == truth.keys()
    for e in truth:
        assert back[e] == truth[e], e
    assert read_skill_library(annotated_root) == library


def test_round_trip_of_unknown_and_repeated_skills(synthetic, tmp_path):
    dataset, truth, library, _ = synthetic
    anns = mixed_annotations(truth)
    root = write_annotated_dataset(dataset, anns, library, tmp_path / "mixed")
    back = read_annotations(open_dataset(root=root))
    for e in anns:
        assert back[e] == anns[e], e
    # episode 0 has two adjacent segments of the same skill; they stay two segments
    assert len(back[0].segments) == 3 and back[0].segments[0].skill == back[0].segments[1].skill
    assert back[1].segments[1].skill == -1
    assert back[2].keyframes[-1] == anns[2].length - 3  # last keyframe before the last frame


def test_lerobot_loads_the_output_with_the_new_columns(synthetic, annotated_root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    source, truth, library, _ = synthetic
    ds = LeRobotDataset("local/synthetic_annotated", root=annotated_root, video_backend="pyav")
    assert ds.meta.features[KEYFRAME]["dtype"] == "bool"
    assert ds.meta.features[SKILL_INDEX]["dtype"] == "int64"
    assert ds.meta.features[SKILL_CONFIDENCE]["dtype"] == "float32"
    assert ds.meta.features["language_persistent"]["dtype"] == "language"
    assert len(ds) == len(source)
    for e, ann in truth.items():
        lo, hi = _episode_rows(ds, e)
        for f in (0, ann.segments[0].end, ann.segments[1].start, ann.length - 1):
            item = ds[lo + f]
            assert item[SKILL_INDEX].item() == ann.skill_index[f]
            assert item[KEYFRAME].item() == (f in ann.keyframes)
            assert item[SKILL_CONFIDENCE].item() == pytest.approx(1.0)
            ref = source[lo + f]
            for key in ("observation.state", "action", "timestamp", "task_index"):
                assert np.array_equal(item[key].numpy(), ref[key].numpy()), key
            assert item["task"] == ref["task"]
            assert np.array_equal(
                item["observation.images.top"].numpy(), ref["observation.images.top"].numpy()
            )
    stats = json.loads((annotated_root / "meta/stats.json").read_text())
    n_key = sum(len(a.keyframes) for a in truth.values())
    assert stats[KEYFRAME]["mean"][0] == pytest.approx(n_key / len(ds), rel=1e-5)
    all_skills = np.concatenate([a.skill_index for a in truth.values()])
    assert stats[SKILL_INDEX]["min"] == [all_skills.min()] and stats[SKILL_INDEX]["max"] == [all_skills.max()]
    src_stats = json.loads((source.root / "meta/stats.json").read_text())
    for key in ("action", "observation.state"):  # recomputed from the same numbers
        assert stats[key].keys() == src_stats[key].keys()
        for name in stats[key]:
            np.testing.assert_allclose(stats[key][name], src_stats[key][name], rtol=1e-6)


def test_active_at_gives_the_subtask_around_boundaries(synthetic, tmp_path):
    from lerobot.datasets.language_render import active_at

    dataset, truth, library, _ = synthetic
    anns = mixed_annotations(truth)
    ds = open_dataset(root=write_annotated_dataset(dataset, anns, library, tmp_path / "mixed"))
    for e, ann in anns.items():
        lo, hi = _episode_rows(ds, e)
        rows = ds[lo]["language_persistent"]
        assert [r["style"] for r in rows] == ["subtask"] * len(ann.segments)
        for seg in ann.segments:
            for f in {seg.start - 1, seg.start, seg.start + 1, seg.end} & set(range(ann.length)):
                item = ds[lo + f]
                assert item["language_persistent"] == rows  # the whole episode's list on every frame
                row = active_at(float(item["timestamp"]), persistent=rows, style="subtask")
                skill = int(ann.skill_index[f])
                assert row["content"] == (None if skill == -1 else library.texts[skill]), (e, f)


def test_training_copy_without_language_rows(synthetic, annotated_root, tmp_path):
    """language_rows=False: the per-frame columns only; re-annotating an annotated dataset that way
    also drops its language rows. (Without the rows two adjacent segments of one skill read back as
    one, so the round trip is checked on annotations without such pairs.)"""
    dataset, anns, library, _ = synthetic
    for source in (dataset, open_dataset(root=annotated_root)):
        root = write_annotated_dataset(
            source, anns, library, tmp_path / "lean", language_rows=False, overwrite=True
        )
        ds = open_dataset(root=root)
        assert "language_persistent" not in ds.meta.features and "language_persistent" not in ds[0]
        back = read_annotations(ds)
        assert all(back[e] == anns[e] for e in anns)


def test_skills_json_holds_library_and_provenance(annotated_root, synthetic):
    library = synthetic[2]
    doc = json.loads((annotated_root / SKILLS_META_FILE).read_text())
    assert SkillLibrary.from_dict(doc) == library
    assert doc["library_sha256"] == library.sha256()
    prov = doc["provenance"]
    assert prov["annotator"] == "ground_truth" and prov["checkpoint_sha256"] == "ab" * 32
    assert prov["parameters"] == {"k": 1} and prov["annotator_version"] and prov["source_repo_id"]


def test_source_untouched_and_overwrite(synthetic, tmp_path):
    dataset, truth, library, root = synthetic
    before = tree_checksums(root)
    out = write_annotated_dataset(dataset, truth, library, tmp_path / "out")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        write_annotated_dataset(dataset, truth, library, out)
    anns = mixed_annotations(truth)
    write_annotated_dataset(dataset, anns, library, out, overwrite=True)
    assert read_annotations(open_dataset(root=out))[0] == anns[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temp folder left behind
    # re-annotating an annotated dataset replaces its columns and subtask rows
    again = write_annotated_dataset(open_dataset(root=out), truth, library, tmp_path / "again")
    assert read_annotations(open_dataset(root=again)) == truth
    assert tree_checksums(root) == before
    with pytest.raises(ValueError, match="overlaps the source"):
        write_annotated_dataset(dataset, truth, library, root / "inside", overwrite=True)
    assert tree_checksums(root) == before


def _bad_inputs(truth, library):
    t = dict(truth)
    short = EpisodeAnnotation.from_segments(1, truth[1].length - 1, [(0, truth[1].length - 2, 0)])
    wrong_idx = EpisodeAnnotation.from_segments(0, truth[1].length, [(0, truth[1].length - 1, 0)])
    big_skill = EpisodeAnnotation.from_segments(2, truth[2].length, [(0, truth[2].length - 1, len(library))])
    extra = EpisodeAnnotation.from_segments(3, 5, [(0, 4, 0)])
    return [
        ({0: t[0], 2: t[2]}, "No annotation for episode\\(s\\) \\[1\\]"),
        ({**t, 1: short}, "Episode 1 has 24 frames but its annotation has length 23"),
        ({**t, 1: wrong_idx}, "stored under episode 1 says it is for episode 0"),
        ({**t, 2: big_skill}, "Episode 2 uses skill index 4"),
        ({**t, 3: extra}, "episode\\(s\\) \\[3\\], which"),
        ({**t, 0: "not an annotation"}, "not an EpisodeAnnotation"),
    ]


def test_bad_inputs_raise_and_leave_nothing_behind(synthetic, tmp_path):
    dataset, truth, library, root = synthetic
    before = tree_checksums(root)
    parent = tmp_path / "outputs"
    for anns, match in _bad_inputs(truth, library):
        with pytest.raises(AnnotationMismatchError, match=match):
            write_annotated_dataset(dataset, anns, library, parent / "out")
        assert not parent.exists()
    with pytest.raises(ValueError, match="JSON-serialisable"):
        write_annotated_dataset(dataset, truth, library, parent / "out", provenance={"when": object()})
    assert not parent.exists()
    with pytest.raises(AnnotationError):
        EpisodeAnnotation.from_segments(0, truth[0].length, [(0, truth[0].length - 1, 0)], confidence=[1.0])
    assert tree_checksums(root) == before


def test_failure_while_copying_leaves_no_temp_and_keeps_old_output(synthetic, tmp_path):
    """A source whose video file is gone fails inside dataset_tools, after the temp folder exists."""
    dataset, truth, library, root = synthetic
    broken_root = tmp_path / "broken_source"
    shutil.copytree(root, broken_root)
    broken = open_dataset(root=broken_root)
    for video in (broken_root / "videos").rglob("*.mp4"):
        video.unlink()
    parent = tmp_path / "outputs"
    parent.mkdir()
    with pytest.raises(FileNotFoundError):
        write_annotated_dataset(broken, truth, library, parent / "out")
    assert list(parent.iterdir()) == []
    existing = write_annotated_dataset(dataset, truth, library, parent / "out")
    kept = tree_checksums(existing)
    with pytest.raises(FileNotFoundError):
        write_annotated_dataset(broken, mixed_annotations(truth), library, existing, overwrite=True)
    assert tree_checksums(existing) == kept and [p.name for p in parent.iterdir()] == ["out"]

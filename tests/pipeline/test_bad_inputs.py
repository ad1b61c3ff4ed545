"""Every bad input of issue 4 gives a clear error, and nothing is written."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from kisa_lerobot.data import CameraKeyError, NoAnnotationsError, Skill, SkillLibrary, SkillLibraryError
from kisa_lerobot.data.synthetic import make_synthetic_dataset
from kisa_lerobot.encoders import (
    EmbeddingCache,
    EmptyEpisodeError,
    NonFiniteEmbeddingError,
    make_vision_encoder,
)
from kisa_lerobot.encoders.cache import CacheKey, dataset_fingerprint
from kisa_lerobot.pipeline.annotate_job import AnnotateConfig, run
from kisa_lerobot.pipeline.annotator import EpisodeTooShortError, KisaAnnotator
from kisa_lerobot.pipeline.checkpoint import CONFIG_FILE, CheckpointMismatchError, SkillLibraryMismatchError
from kisa_lerobot.pipeline.training import run_training


@pytest.fixture(scope="module")
def annotator(trained, vision):
    return KisaAnnotator.from_pretrained(trained[0], device="cpu", vision_encoder=vision)


def _frames(n=6):
    return np.random.default_rng(0).integers(0, 255, size=(n, 48, 48, 3), dtype=np.uint8)


def _leftovers(folder):
    return [p.name for p in folder.iterdir()]


@pytest.mark.parametrize(
    "skills, message",
    [([], "empty"), ([{"name": "a"}, {"name": "a"}], "Duplicate skill name 'a'")],
    ids=["empty", "duplicate"],
)
def test_empty_or_duplicate_skill_library(trained, labelled, tmp_path, skills, message):
    path = tmp_path / "library.json"
    path.write_text(json.dumps({"version": 1, "skills": skills}))
    cfg = AnnotateConfig(
        checkpoint=str(trained[0]),
        root=str(labelled[0].root),
        new_root=str(tmp_path / "out"),
        skill_library=str(path),
        device="cpu",
    )
    with pytest.raises(SkillLibraryError, match=message):
        run(cfg)
    assert not (tmp_path / "out").exists()


def test_skill_library_different_from_the_checkpoint(annotator, labelled, tmp_path):
    lib = annotator.library
    other = SkillLibrary((*lib.skills[:-1], Skill("open_drawer", ("open the drawer",))))
    with pytest.raises(SkillLibraryMismatchError) as err:
        annotator.annotate_video(_frames(), other)
    msg = str(err.value)
    assert f"missing from the given library: ['{lib.names[-1]}']" in msg
    assert "skills not in the checkpoint: ['open_drawer']" in msg
    with pytest.raises(SkillLibraryMismatchError):
        annotator.annotate_dataset(labelled[0], tmp_path / "out", skill_library=other, progress=False)
    assert not (tmp_path / "out").exists()
    reordered = SkillLibrary(tuple(reversed(lib.skills)))
    with pytest.raises(SkillLibraryMismatchError, match="another order"):
        annotator.annotate_video(_frames(), reordered)
    reworded = SkillLibrary((Skill(lib.names[0], ("do something else",)), *lib.skills[1:]))
    with pytest.raises(SkillLibraryMismatchError, match=f"instructions of '{lib.names[0]}' differ"):
        annotator.annotate_video(_frames(), reworded)


def test_checkpoint_of_another_encoder_or_size(trained, tmp_path):
    other = make_vision_encoder("efficientnet-lite0", image_size=96)
    with pytest.raises(CheckpointMismatchError, match="64px.*96px"):
        KisaAnnotator.from_pretrained(trained[0], device="cpu", vision_encoder=other)
    edited = tmp_path / "ckpt"
    shutil.copytree(trained[0], edited)
    doc = json.loads((edited / CONFIG_FILE).read_text())
    doc["temporal"]["width"] = 64
    (edited / CONFIG_FILE).write_text(json.dumps(doc))
    with pytest.raises(CheckpointMismatchError, match="do not fit the sizes in config.json"):
        KisaAnnotator.from_pretrained(edited, device="cpu")
    ann = KisaAnnotator.from_pretrained(trained[0], device="cpu")
    with pytest.raises(CheckpointMismatchError, match="do not fit this checkpoint"):
        ann.annotate_embeddings(torch.zeros(5, 512), np.arange(5), 5)


def test_zero_and_one_frame_episodes(annotator, labelled, tmp_path):
    with pytest.raises(EmptyEpisodeError, match="0 frames"):
        annotator.annotate_video(_frames(0))
    with pytest.raises(EpisodeTooShortError, match="1 frame"):
        annotator.annotate_video(_frames(1))
    ds, _, _ = make_synthetic_dataset(
        tmp_path / "short",
        num_episodes=2,
        segment_lengths=((5, 6), (1,)),
        use_videos=False,
        image_size=(48, 48),
    )
    with pytest.raises(EpisodeTooShortError, match="Episode 1 .* 1 frame"):
        annotator.annotate_dataset(ds, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_missing_camera(annotator, labelled, tmp_path):
    with pytest.raises(
        CameraKeyError, match=r"observation.images.wrist.*available camera keys: \['observation.images.top'\]"
    ):
        annotator.annotate_dataset(
            labelled[0], tmp_path / "out", camera_key="observation.images.wrist", progress=False
        )
    assert not (tmp_path / "out").exists()


def test_non_finite_embeddings(annotator, labelled, tmp_path):
    source = labelled[0]
    cp = annotator.checkpoint
    key = CacheKey(
        dataset_fingerprint(source), 2, cp.camera_key, annotator.vision_encoder.name, cp.sampling.id
    )
    n = int(source.meta.episodes[2]["length"])
    emb = torch.zeros(n, cp.vision.dim)
    emb[3, 7] = float("nan")
    EmbeddingCache(tmp_path / "cache").save(key, {"embeddings": emb, "indices": torch.arange(n)})
    with pytest.raises(NonFiniteEmbeddingError, match="Episode 2 .*1 of .* NaN or inf"):
        annotator.annotate_dataset(source, tmp_path / "out", cache_dir=tmp_path / "cache", progress=False)
    assert not (tmp_path / "out").exists()
    with pytest.raises(NonFiniteEmbeddingError):
        annotator.annotate_embeddings(emb, np.arange(n), n)


def test_output_directory_exists(annotator, labelled, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="already exists"):
        annotator.annotate_dataset(labelled[0], out, progress=False)
    assert _leftovers(out) == ["keep.txt"] and (out / "keep.txt").read_text() == "mine"
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_training_on_a_dataset_without_annotations(labelled, vision, text, tmp_path):
    from pipeline_helpers import small_train_config

    cfg = small_train_config(labelled[0].root, tmp_path / "ckpt", tmp_path / "cache", steps=2)
    with pytest.raises(NoAnnotationsError, match="carries no annotations"):
        run_training(cfg, vision, text)
    assert not (tmp_path / "ckpt").exists()

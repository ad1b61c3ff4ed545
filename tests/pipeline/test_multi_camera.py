"""KISA watching two cameras at once (``camera_key="a+b"``): per-camera embeddings concatenated,
cached per camera, trained, saved, reloaded and used by both annotation paths."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pipeline_helpers import small_train_config

from kisa_lerobot.data import iter_episodes
from kisa_lerobot.data.dataset_io import CameraKeyError
from kisa_lerobot.encoders.cache import EmbeddingCache
from kisa_lerobot.encoders.embed import embed_dataset_episodes, split_camera_key
from kisa_lerobot.encoders.sampling import FrameSampling
from kisa_lerobot.pipeline.annotator import KisaAnnotator
from kisa_lerobot.pipeline.checkpoint import CheckpointMismatchError, load_checkpoint
from kisa_lerobot.pipeline.training import run_training

TOP, WRIST = "observation.images.top", "observation.images.wrist"
BOTH = f"{TOP}+{WRIST}"


@pytest.fixture(scope="module")
def two_camera(tmp_path_factory):
    """(source dataset with two cameras, labelled copy root)."""
    from kisa_lerobot.data import make_synthetic_dataset, write_annotated_dataset
    from kisa_lerobot.data.writer import default_provenance

    root = tmp_path_factory.mktemp("two_camera")
    source, truth, library = make_synthetic_dataset(
        root / "source",
        num_episodes=6,
        segment_lengths=None,
        use_videos=False,
        seed=5,
        image_size=(48, 48),
        camera_keys=(TOP, WRIST),
    )
    labelled_root = write_annotated_dataset(
        source, truth, library, root / "labelled", provenance=default_provenance(annotator="ground_truth")
    )
    return source, labelled_root


def test_camera_key_parsing():
    assert split_camera_key(TOP) == [TOP]
    assert split_camera_key(f"{TOP} + {WRIST}") == [TOP, WRIST]
    for bad in ("", f"{TOP}+", f"+{WRIST}"):
        with pytest.raises(ValueError, match="empty camera"):
            split_camera_key(bad)
    with pytest.raises(ValueError, match="twice"):
        split_camera_key(f"{TOP}+{TOP}")


def test_two_cameras_concatenate_per_camera_embeddings(two_camera, vision, tmp_path):
    source, _ = two_camera
    sampling = FrameSampling(num_frames=6)
    cache = EmbeddingCache(tmp_path / "cache")
    both = list(
        embed_dataset_episodes(source, vision, BOTH, sampling, cache, episodes=[0, 3], progress=False)
    )
    for cam_index, cam in enumerate((TOP, WRIST)):
        alone = list(
            embed_dataset_episodes(source, vision, cam, sampling, None, episodes=[0, 3], progress=False)
        )
        for (ep, idx, emb), (ep1, idx1, emb1) in zip(both, alone, strict=True):
            assert ep == ep1 and np.array_equal(idx, idx1)
            part = emb[:, cam_index * vision.dim : (cam_index + 1) * vision.dim]
            torch.testing.assert_close(part, emb1)
    assert both[0][2].shape == (6, 2 * vision.dim)
    # the two halves differ: the wrist camera sees the scene mirrored
    assert not torch.allclose(both[0][2][:, : vision.dim], both[0][2][:, vision.dim :])
    # cached per camera: a single-camera pass afterwards reads the same files
    assert len(list((tmp_path / "cache").rglob("*.safetensors"))) == 4
    again = list(embed_dataset_episodes(source, vision, WRIST, sampling, cache, episodes=[3], progress=False))
    torch.testing.assert_close(again[0][2], both[1][2][:, vision.dim :])
    with pytest.raises(CameraKeyError, match="observation.images.side"):
        from kisa_lerobot.pipeline.streaming import check_camera

        check_camera(source, f"{TOP}+observation.images.side")


def test_two_camera_checkpoint_trains_reloads_and_annotates(two_camera, vision, text, tmp_path):
    source, labelled_root = two_camera
    cfg = small_train_config(labelled_root, tmp_path / "ckpt", tmp_path / "cache", steps=20, camera_key=BOTH)
    result = run_training(cfg, vision, text)
    ckpt = load_checkpoint(tmp_path / "ckpt")
    assert ckpt.cameras == [TOP, WRIST] and ckpt.temporal.input_dim == 2 * vision.dim == ckpt.input_dim
    assert result.history and np.isfinite(result.history[-1]["train_loss"])

    annotator = KisaAnnotator.from_pretrained(tmp_path / "ckpt", device="cpu", vision_encoder=vision)
    streamed = dict(annotator.annotate_episodes(source, progress=False))
    assert sorted(streamed) == list(range(source.meta.total_episodes))
    # the in-memory API takes one video per camera and agrees with the dataset path
    frames = {cam: next(iter_episodes(source, cam, episodes=[2])).frames for cam in (TOP, WRIST)}
    video = annotator.annotate_video(frames)
    assert np.array_equal(video.keyframes, streamed[2].keyframes)
    assert np.array_equal(video.frame_skills, streamed[2].frame_skills)

    with pytest.raises(ValueError, match="2 cameras"):
        annotator.annotate_video(frames[TOP])
    with pytest.raises(ValueError, match="no frames for camera"):
        annotator.annotate_video({TOP: frames[TOP]})
    with pytest.raises(ValueError, match="differ in length"):
        annotator.annotate_video({TOP: frames[TOP], WRIST: frames[WRIST][:-1]})
    with pytest.raises(CheckpointMismatchError, match="watches 2 camera"):
        next(annotator.annotate_episodes(source, camera_key=TOP, progress=False))

"""Embedding cache and the streamed dataset embedding, on a real (tiny) LeRobot dataset."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from kisa_lerobot.encoders import (
    CacheKey,
    EmbeddingCache,
    FrameSampling,
    NonFiniteEmbeddingError,
    dataset_fingerprint,
    embed_dataset_episodes,
)
from kisa_lerobot.encoders.base import VisionEncoder

CAM = "observation.images.top"


class Counting(VisionEncoder):
    """Wraps a real encoder and counts the frames it is asked to encode."""

    def __init__(self, inner: VisionEncoder, name: str | None = None):
        self.inner, self.name, self.dim = inner, name or inner.name, inner.dim
        self.image_size, self.device = inner.image_size, inner.device
        self.frames_seen = 0

    def _encode_batch(self, frames):
        self.frames_seen += frames.shape[0]
        return self.inner._encode_batch(frames)


class PoisonedEncoder(Counting):
    """A real encoder whose output is corrupted with NaN at one frame (like broken weights)."""

    def _encode_batch(self, frames):
        out = super()._encode_batch(frames).clone()
        out[0, 0] = float("nan")
        return out


KEY = CacheKey("fp0", 3, CAM, "enc@w/64px", "n100")


def test_get_or_compute_runs_compute_once_and_round_trips(tmp_path):
    cache = EmbeddingCache(tmp_path)
    calls = []
    value = torch.arange(12, dtype=torch.float32).reshape(3, 4)

    def compute():
        calls.append(1)
        return value

    first = cache.get_or_compute(KEY, compute)
    second = cache.get_or_compute(KEY, compute)
    assert len(calls) == 1
    torch.testing.assert_close(first["embeddings"], value)
    torch.testing.assert_close(second["embeddings"], value)
    assert not list(cache.path(KEY).parent.glob(".tmp-*"))  # no temp files left behind


@pytest.mark.parametrize("field", [f.name for f in dataclasses.fields(CacheKey)])
def test_changing_any_key_part_misses(tmp_path, field):
    cache = EmbeddingCache(tmp_path)
    cache.save(KEY, {"embeddings": torch.zeros(2, 2)})
    other = dataclasses.replace(KEY, **{field: 4 if field == "episode_index" else getattr(KEY, field) + "x"})
    assert cache.load(other) is None
    assert cache.load(KEY) is not None


def test_file_written_for_another_key_is_refused(tmp_path):
    cache = EmbeddingCache(tmp_path)
    cache.save(KEY, {"embeddings": torch.zeros(2, 2)})
    other = dataclasses.replace(KEY, episode_index=4)
    cache.path(other).parent.mkdir(parents=True, exist_ok=True)
    cache.path(KEY).rename(cache.path(other))
    with pytest.raises(ValueError, match="was written for key"):
        cache.load(other)


def test_failed_compute_leaves_nothing(tmp_path):
    cache = EmbeddingCache(tmp_path)

    def boom():
        raise RuntimeError("encoder crashed")

    with pytest.raises(RuntimeError):
        cache.get_or_compute(KEY, boom)
    assert cache.load(KEY) is None


def test_fingerprint_tells_datasets_apart(synthetic_dataset, tmp_path):
    from kisa_lerobot.data.dataset_io import open_dataset
    from kisa_lerobot.data.synthetic import make_synthetic_dataset

    ds, _, _ = synthetic_dataset
    fp = dataset_fingerprint(ds)
    assert fp == dataset_fingerprint(open_dataset(ds.repo_id, root=ds.root))  # reopening: same
    other, _, _ = make_synthetic_dataset(
        tmp_path / "other", num_episodes=1, segment_lengths=((5, 6),), seed=1, use_videos=False
    )
    assert dataset_fingerprint(other) != fp


def test_embed_streams_caches_and_never_reencodes(synthetic_dataset, efficientnet, tmp_path):
    from kisa_lerobot.data.dataset_io import iter_episodes

    ds, annotations, _ = synthetic_dataset
    cache = EmbeddingCache(tmp_path / "cache")
    sampling = FrameSampling(num_frames=10)
    enc = Counting(efficientnet)
    first = list(embed_dataset_episodes(ds, enc, CAM, sampling, cache))
    lengths = [ds.meta.episodes[e]["length"] for e in range(3)]
    assert [e for e, _, _ in first] == [0, 1, 2]
    assert enc.frames_seen == 30
    for (_, idx, emb), n in zip(first, lengths, strict=True):
        np.testing.assert_array_equal(idx, sampling.sample_indices(n))
        assert emb.shape == (10, 1280) and emb.dtype == torch.float32

    # the embeddings are exactly the encoder's output on the decoded sampled frames
    ep1 = next(iter_episodes(ds, CAM, None, [1]))
    torch.testing.assert_close(
        first[1][2], efficientnet.encode_frames(ep1.frames[first[1][1]]), rtol=1e-5, atol=1e-5
    )

    again = list(embed_dataset_episodes(ds, enc, CAM, sampling, cache, episodes=[2, 0]))
    assert enc.frames_seen == 30  # all hits: encoder not called
    assert [e for e, _, _ in again] == [2, 0]
    torch.testing.assert_close(again[0][2], first[2][2], rtol=0, atol=0)

    # another sampling, or another encoder name, is a miss
    list(embed_dataset_episodes(ds, enc, CAM, FrameSampling(stride=5), cache, episodes=[0]))
    assert enc.frames_seen == 30 + len(FrameSampling(stride=5).sample_indices(lengths[0]))
    renamed = Counting(efficientnet, name=efficientnet.name + "-other")
    list(embed_dataset_episodes(ds, renamed, CAM, sampling, cache, episodes=[0]))
    assert renamed.frames_seen == 10


def test_embed_without_cache_and_bad_inputs(synthetic_dataset, efficientnet, tmp_path):
    ds, _, _ = synthetic_dataset
    out = list(embed_dataset_episodes(ds, efficientnet, CAM, FrameSampling(stride=8), None, episodes=[0]))
    assert len(out) == 1 and out[0][1][-1] == ds.meta.episodes[0]["length"] - 1
    with pytest.raises(KeyError, match="available camera keys"):
        next(embed_dataset_episodes(ds, efficientnet, "observation.images.wrist"))
    with pytest.raises(IndexError, match="episodes 0..2"):
        next(embed_dataset_episodes(ds, efficientnet, CAM, episodes=[7]))
    cache = EmbeddingCache(tmp_path / "cache")
    with pytest.raises(NonFiniteEmbeddingError, match="episode 0 of .*NaN or Inf"):
        next(
            embed_dataset_episodes(ds, PoisonedEncoder(efficientnet), CAM, FrameSampling(num_frames=4), cache)
        )
    assert not any(p.suffix == ".safetensors" for p in (tmp_path / "cache").rglob("*"))  # nothing cached

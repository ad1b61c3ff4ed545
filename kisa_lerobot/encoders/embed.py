"""Frame embeddings of a dataset's episodes, streamed one episode at a time through the cache.

Memory stays flat in the number of episodes and in their length: each episode's sampled frames are
decoded and encoded a few batches at a time, cached and yielded before the next episode is touched. Episodes already in the cache are not decoded at all
(their length comes from the dataset's metadata), so a second pass costs only file reads.

Several cameras can be watched at once: ``camera_key`` may join feature keys with ``+``
(``observation.images.static+observation.images.gripper``). Each camera is embedded and cached on its
own and a frame's embedding is the concatenation, in the order given. This matters on tabletop
scenes: from a static view a block is a few pixels, the wrist camera sees it turn (the Playtable
A/B is in docs/results.md).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
import torch
from tqdm import tqdm

from kisa_lerobot.cli import ConfigError
from kisa_lerobot.encoders.base import NonFiniteEmbeddingError, VisionEncoder
from kisa_lerobot.encoders.cache import CacheKey, EmbeddingCache, dataset_fingerprint
from kisa_lerobot.encoders.sampling import EmptyEpisodeError, FrameSampling

if TYPE_CHECKING:
    from kisa_lerobot.encoders.augment import FrameAugmentation


def _episode_length(dataset, episode_index: int) -> int:
    ep = dataset.meta.episodes[int(episode_index)]
    return int(ep["dataset_to_index"]) - int(ep["dataset_from_index"])


CAMERA_SEPARATOR = "+"


def split_camera_key(camera_key: str) -> list[str]:
    """The cameras named by ``camera_key`` (one feature key, or several joined with ``+``)."""
    cams = [c.strip() for c in str(camera_key).split(CAMERA_SEPARATOR)]
    if not camera_key or any(not c for c in cams):
        raise ConfigError(
            f"camera_key {camera_key!r} names an empty camera; give one feature key or several joined with "
            f"'{CAMERA_SEPARATOR}', e.g. observation.images.static{CAMERA_SEPARATOR}observation.images.gripper."
        )
    if len(set(cams)) != len(cams):
        raise ConfigError(f"camera_key {camera_key!r} names a camera twice; list each camera once.")
    return cams


def embed_dataset_episodes(
    dataset,
    vision_encoder: VisionEncoder,
    camera_key: str,
    sampling: FrameSampling | None = None,
    cache: EmbeddingCache | None = None,
    episodes: list[int] | None = None,
    batch_size: int = 64,
    progress: bool = True,
    augmentation: FrameAugmentation | None = None,
) -> Iterator[tuple[int, np.ndarray, torch.Tensor]]:
    """Yield `(episode_index, indices, embeddings)` per episode, in the order of `episodes`.

    `indices`: int64 [T'] native frame indices that were encoded (see `FrameSampling`);
    `embeddings`: float32 [T', dim x number of cameras in `camera_key`]. `cache=None` disables caching.
    `augmentation`: embed that augmented view of the frames instead (cached under its own key).
    """
    cams = split_camera_key(camera_key)
    streams = [
        _embed_camera(
            dataset, vision_encoder, cam, sampling, cache, episodes, batch_size, progress, augmentation
        )
        for cam in cams
    ]
    if len(streams) == 1:
        yield from streams[0]
        return
    for parts in zip(*streams, strict=True):
        episode, indices = parts[0][0], parts[0][1]
        if any(p[0] != episode or not np.array_equal(p[1], indices) for p in parts):
            raise RuntimeError(f"cameras {cams} disagree on the frames of episode {episode}")
        yield episode, indices, torch.cat([p[2] for p in parts], dim=-1)


def _embed_camera(
    dataset,
    vision_encoder: VisionEncoder,
    camera_key: str,
    sampling: FrameSampling | None,
    cache: EmbeddingCache | None,
    episodes: list[int] | None,
    batch_size: int,
    progress: bool,
    augmentation: FrameAugmentation | None = None,
) -> Iterator[tuple[int, np.ndarray, torch.Tensor]]:
    from kisa_lerobot.data.dataset_io import camera_keys, iter_frame_chunks

    sampling = sampling or FrameSampling()
    cams = camera_keys(dataset)
    if camera_key not in cams:
        raise KeyError(
            f"camera {camera_key!r} is not in dataset {dataset.meta.repo_id}; available camera keys: {cams}"
        )
    total = int(dataset.meta.total_episodes)
    wanted = list(range(total)) if episodes is None else [int(e) for e in episodes]
    for e in wanted:
        if not 0 <= e < total:
            raise IndexError(f"episode {e} is not in {dataset.meta.repo_id} (episodes 0..{total - 1})")

    fingerprint = dataset_fingerprint(dataset) if cache is not None else ""

    encoder_id = vision_encoder.name if augmentation is None else f"{vision_encoder.name}|{augmentation.id}"

    def key(e: int) -> CacheKey:
        return CacheKey(fingerprint, e, camera_key, encoder_id, sampling.id)

    plan: dict[int, np.ndarray] = {}
    for e in wanted:
        try:
            plan[e] = sampling.sample_indices(_episode_length(dataset, e))
        except EmptyEpisodeError as err:
            raise EmptyEpisodeError(f"episode {e} of {dataset.meta.repo_id}: {err}") from None

    # only existence is checked up front; hits are read one at a time so memory stays flat
    in_cache = {e: cache is not None and cache.path(key(e)).is_file() for e in wanted}

    desc = f"Embedding {camera_key}" + ("" if augmentation is None else f" ({augmentation.id})")
    bar = tqdm(wanted, desc=desc, unit="ep", disable=not progress, leave=False)
    for e in bar:
        indices = plan[e]
        if in_cache[e]:
            hit = cache.load(key(e))
            if hit is None:
                raise FileNotFoundError(f"cache file {cache.path(key(e))} disappeared while embedding")
            if "indices" not in hit or not np.array_equal(hit["indices"].numpy(), indices):
                raise ValueError(
                    f"cached indices of episode {e} do not match the sampling {sampling.id}; "
                    f"delete the cache folder {cache.root}"
                )
            yield e, indices, hit["embeddings"]
            continue
        try:
            # only the sampled frames are decoded into memory, a few batches at a time (whole batches,
            # so the encoder sees the batches it would see for the episode at once)
            chunks = iter_frame_chunks(dataset, e, camera_key, indices, chunk=4 * batch_size)
            if augmentation is not None:
                chunks = (augmentation(c, e, camera_key) for c in chunks)
            emb = torch.cat([vision_encoder.encode_frames(c, batch_size=batch_size) for c in chunks])
        except NonFiniteEmbeddingError as err:
            raise NonFiniteEmbeddingError(f"episode {e} of {dataset.meta.repo_id}: {err}") from None
        if cache is not None:
            cache.save(key(e), {"embeddings": emb, "indices": torch.from_numpy(indices)})
        yield e, indices, emb

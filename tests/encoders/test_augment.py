"""Augmented views of an episode's frames: seeded, one look per episode shared by its cameras, and
embedded once into a cache of their own beside the plain embeddings (a real encoder, a real tiny
LeRobot dataset)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_cache_embed import CAM, Counting

from kisa_lerobot.encoders import EmbeddingCache, FrameSampling, embed_dataset_episodes
from kisa_lerobot.encoders.augment import AugmentConfig


def _frames(seed=0, t=6):
    return np.random.default_rng(seed).integers(0, 256, size=(t, 32, 40, 3), dtype=np.uint8)


def test_a_view_is_seeded_keeps_one_look_per_episode_and_shifts_each_camera_apart():
    cfg = AugmentConfig(views=2, translate=0.1)
    frames = _frames()
    a = cfg.view(0)(frames, episode_index=3, camera_key="cam.a")
    assert a.shape == frames.shape and a.dtype == np.uint8
    np.testing.assert_array_equal(a, cfg.view(0)(frames, 3, "cam.a"))  # seeded
    assert not np.array_equal(a, frames)
    assert not np.array_equal(a, cfg.view(1)(frames, 3, "cam.a"))  # another view, another look
    assert not np.array_equal(a, cfg.view(0)(frames, 4, "cam.a"))  # another episode, another look
    p, q = cfg.view(0).params(3, "cam.a"), cfg.view(0).params(3, "cam.b")
    looks = ("brightness", "contrast", "saturation", "hue")
    assert [p[k] for k in looks] == [q[k] for k in looks]  # the cameras share the episode's look
    assert (p["dx"], p["dy"]) != (q["dx"], q["dy"])  # ... each is moved on its own
    # the same look on every frame: a frame alone gets what it gets inside the episode
    np.testing.assert_array_equal(cfg.view(0)(frames[2:3], 3, "cam.a"), a[2:3])


def test_the_draws_stay_inside_the_configured_ranges():
    cfg = AugmentConfig(views=1, brightness=0.2, contrast=0.1, saturation=0.3, hue=0.01, translate=0.04)
    draws = [cfg.view(0).params(e, "cam") for e in range(200)]
    for key, bound in (("brightness", 0.2), ("contrast", 0.1), ("saturation", 0.3)):
        values = np.array([d[key] for d in draws])
        assert values.min() >= 1 - bound and values.max() <= 1 + bound and values.std() > bound / 4
    assert max(abs(d["hue"]) for d in draws) <= 0.01
    assert max(max(abs(d["dx"]), abs(d["dy"])) for d in draws) <= 0.04
    # no change asked for, none made
    still = AugmentConfig(views=1, brightness=0, contrast=0, saturation=0, hue=0, translate=0).view(0)
    np.testing.assert_array_equal(still(_frames(1), 0, "cam"), _frames(1))


@pytest.mark.parametrize(
    ("field", "value"), [("views", -1), ("brightness", 1.0), ("hue", 0.6), ("translate", 0.5)]
)
def test_bad_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=f"augment.{field}"):
        AugmentConfig(**{field: value})
    with pytest.raises(IndexError):
        AugmentConfig(views=2).view(2)


def test_each_view_is_embedded_once_into_its_own_cache(efficientnet, synthetic_dataset, tmp_path):
    ds = synthetic_dataset[0]
    enc = Counting(efficientnet)
    cache = EmbeddingCache(tmp_path)
    sampling = FrameSampling(num_frames=10)
    cfg = AugmentConfig(views=2)

    def embed(augmentation):
        return [
            e
            for _, _, e in embed_dataset_episodes(
                ds, enc, CAM, sampling, cache, progress=False, augmentation=augmentation
            )
        ]

    plain = embed(None)
    views = [embed(cfg.view(v)) for v in range(2)]
    assert enc.frames_seen == 3 * 3 * 10  # three embeddings of three episodes of 10 frames
    for view in views:
        for p, v in zip(plain, view, strict=True):
            assert p.shape == v.shape and not torch.allclose(p, v)
    assert not torch.allclose(views[0][0], views[1][0])
    again = [embed(None), embed(cfg.view(0)), embed(cfg.view(1))]
    assert enc.frames_seen == 90  # every view read back from the cache
    for first, second in zip([plain, *views], again, strict=True):
        for a, b in zip(first, second, strict=True):
            torch.testing.assert_close(a, b)
    # another augmentation setting is another cache entry
    embed(AugmentConfig(views=1, brightness=0.1).view(0))
    assert enc.frames_seen == 120

"""kisa-train with augmented views (`--augment.views`): every training episode joins again under each
view's look with its own labels, the validation split stays plain, and the run is recorded."""

from __future__ import annotations

import torch
from pipeline_helpers import small_train_config

from kisa_lerobot.encoders.augment import AugmentConfig
from kisa_lerobot.pipeline.training import prepare_training_data, run_training


def test_views_join_training_with_their_labels_and_validation_stays_plain(labelled, vision, text, tmp_path):
    cache = tmp_path / "cache"
    plain = prepare_training_data(small_train_config(labelled[3], tmp_path / "a", cache), vision, text)
    cfg = small_train_config(labelled[3], tmp_path / "ckpt", cache, steps=10, augment=AugmentConfig(views=2))
    data = prepare_training_data(cfg, vision, text)
    n = len(plain.train)
    assert len(data.train) == 3 * n
    assert [e.episode_index for e in data.val] == [e.episode_index for e in plain.val]
    for a, b in zip(plain.val, data.val, strict=True):
        torch.testing.assert_close(a.embeddings, b.embeddings)
    for v in (1, 2):
        for p, e in zip(plain.train, data.train[v * n : (v + 1) * n], strict=True):
            assert e.episode_index == p.episode_index and e.segments == p.segments
            assert e.embeddings.shape == p.embeddings.shape and not torch.allclose(e.embeddings, p.embeddings)
    for p, e in zip(plain.train, data.train[:n], strict=True):
        torch.testing.assert_close(p.embeddings, e.embeddings)
    assert data.info["augment"]["augmented_episodes"] == 2 * n
    result = run_training(cfg, vision, text)  # trains on them; the checkpoint records the views
    assert result.checkpoint.train["augment"]["views"] == 2

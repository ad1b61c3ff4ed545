"""The robot's own state as a second stream, end to end: train, checkpoint, annotate, missing keys."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from pipeline_helpers import small_train_config

from kisa_lerobot.data import open_dataset
from kisa_lerobot.data.state import StateKeyError
from kisa_lerobot.pipeline.annotator import KisaAnnotator
from kisa_lerobot.pipeline.checkpoint import load_checkpoint
from kisa_lerobot.pipeline.training import run_training


@pytest.fixture(scope="module")
def state_checkpoint(labelled, vision, text, tmp_path_factory):
    root = tmp_path_factory.mktemp("state")
    cfg = small_train_config(
        labelled[3], root / "ckpt", root / "cache", steps=12, state_keys="observation.state", motion=True
    )
    return root, run_training(cfg, vision, text)


def test_state_stream_trains_round_trips_and_drives_the_annotation(state_checkpoint, labelled, vision):
    root, result = state_checkpoint
    ds = open_dataset(None, root=labelled[3])
    doc = json.loads((root / "ckpt" / "config.json").read_text())
    assert doc["state_keys"] == "observation.state" and doc["temporal"]["state_dim"] == 4
    stats = ds.meta.stats["observation.state"]
    np.testing.assert_allclose(doc["state_stats"]["mean"], np.ravel(stats["mean"]), rtol=1e-6)
    ckpt = load_checkpoint(root / "ckpt")
    module = ckpt.build_module()
    np.testing.assert_allclose(module.state_mean.numpy(), np.ravel(stats["mean"]), rtol=1e-6)
    np.testing.assert_allclose(module.state_std.numpy(), np.ravel(stats["std"]), rtol=1e-6)
    ep = result.checkpoint  # the returned module and the rebuilt one agree bit for bit
    x = torch.randn(1, 9, module.frame_dim)
    torch.testing.assert_close(module(x), result.module.eval()(x), rtol=0, atol=0)
    assert ep.state_keys == "observation.state"

    annotator = KisaAnnotator.from_pretrained(root / "ckpt", device="cpu", vision_encoder=vision)
    results = dict(annotator.annotate_episodes(ds, progress=False))
    assert sorted(results) == list(range(ds.meta.total_episodes))
    # the state reaches the module: the same frames with another state give other similarities
    r = results[0]
    emb = vision.encode_frames(
        np.stack(
            [
                ds[int(ds.meta.episodes[0]["dataset_from_index"]) + int(i)]["observation.images.top"]
                .permute(1, 2, 0)
                .mul(255)
                .round()
                .byte()
                .numpy()
                for i in r.sampled_indices
            ]
        )
    )
    state = torch.stack(
        [
            ds[int(ds.meta.episodes[0]["dataset_from_index"]) + int(i)]["observation.state"]
            for i in r.sampled_indices
        ]
    )
    same = annotator.annotate_embeddings(torch.cat([emb, state], -1), r.sampled_indices, r.length)
    np.testing.assert_allclose(same.similarity, r.similarity, atol=1e-4)
    other = annotator.annotate_embeddings(torch.cat([emb, state.flip(0)], -1), r.sampled_indices, r.length)
    assert np.abs(other.similarity - r.similarity).max() > 1e-3
    with pytest.raises(ValueError, match=r"also reads the robot state observation.state \(4 features"):
        annotator.annotate_video(np.zeros((r.length, 48, 48, 3), np.uint8))


def test_a_dataset_without_the_state_keys_is_refused(state_checkpoint, labelled, vision, text, tmp_path):
    from lerobot.datasets.dataset_tools import remove_feature

    root, _ = state_checkpoint
    ds = open_dataset(None, root=labelled[3])
    stripped = remove_feature(
        ds, "observation.state", output_dir=tmp_path / "no_state", repo_id="local/no_state"
    )
    stripped = open_dataset(None, root=tmp_path / "no_state")
    annotator = KisaAnnotator.from_pretrained(root / "ckpt", device="cpu", vision_encoder=vision)
    with pytest.raises(
        StateKeyError, match=r"has no float feature \['observation.state'\].*its 1-D float features are"
    ):
        next(annotator.annotate_episodes(stripped, progress=False))
    with pytest.raises(StateKeyError, match="observation.velocity"):
        run_training(
            small_train_config(
                labelled[3], tmp_path / "c", tmp_path / "cache", steps=2, state_keys="observation.velocity"
            ),
            vision,
            text,
        )

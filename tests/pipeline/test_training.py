"""kisa-train: a few steps lower the loss, checkpoints round-trip exactly, resuming continues."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import pytest
import torch
from pipeline_helpers import small_train_config

from kisa_lerobot.model.temporal import TemporalModule
from kisa_lerobot.pipeline.checkpoint import CONFIG_FILE, load_checkpoint
from kisa_lerobot.pipeline.training import evaluate_loss, prepare_training_data, run_training


def test_training_lowers_the_loss(trained, vision, text):
    ckpt_dir, result, cfg = trained
    data = prepare_training_data(cfg, vision, text)  # embeddings come from the cache now
    torch.manual_seed(cfg.loop.seed)
    untrained = TemporalModule(result.checkpoint.temporal)
    episodes = data.train + data.val
    before = evaluate_loss(untrained, episodes, data.text_embeddings, cfg.loss, 4, "cpu")
    after = evaluate_loss(result.module, episodes, data.text_embeddings, cfg.loss, 4, "cpu")
    assert after < 0.6 * before, (before, after)
    losses = [h["val_loss"] for h in result.history]
    assert losses[-1] < losses[0], losses


def test_checkpoint_round_trip(trained):
    ckpt_dir, result, cfg = trained
    doc = json.loads((ckpt_dir / CONFIG_FILE).read_text())
    assert doc["skill_library_sha256"] == result.checkpoint.library.sha256()
    assert (
        doc["vision_encoder"]["id"].startswith("efficientnet-lite0@")
        and doc["vision_encoder"]["image_size"] == 64
    )
    assert doc["text_encoder"]["id"].startswith("minilm-l6-v2@")
    assert doc["temporal"]["width"] == 32 and doc["step"] == 40
    assert doc["peak_selection"]["val_episodes"] == 2  # chosen on the 2 validation episodes
    assert not list(ckpt_dir.glob("*.pt")) and not list(ckpt_dir.glob("*.pkl"))

    loaded = load_checkpoint(ckpt_dir)
    assert loaded.peak == result.checkpoint.peak and loaded.step == 40
    assert loaded.sha256 == result.checkpoint.sha256
    module = loaded.build_module()
    x = torch.randn(1, 23, loaded.temporal.input_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        assert torch.equal(module(x), result.module.eval()(x))
    assert torch.equal(loaded.text_embeddings, result.checkpoint.text_embeddings)


def test_resume_continues_the_step_count_and_matches_an_uninterrupted_run(labelled, vision, text, tmp_path):
    cache = tmp_path / "cache"
    straight = run_training(small_train_config(labelled[3], tmp_path / "a", cache, steps=12), vision, text)
    run_training(small_train_config(labelled[3], tmp_path / "b", cache, steps=6), vision, text)
    shutil.copytree(tmp_path / "b", tmp_path / "b_at_6")
    resumed = run_training(
        small_train_config(labelled[3], tmp_path / "b", cache, steps=12, resume=True), vision, text
    )
    assert resumed.step == 12 and load_checkpoint(tmp_path / "b").step == 12
    opt = load_checkpoint(tmp_path / "b", with_optimizer=True).optimizer_state
    assert all(int(s["step"]) == 12 for s in opt["state"].values())
    for k, v in straight.module.state_dict().items():
        torch.testing.assert_close(resumed.module.state_dict()[k], v, rtol=1e-5, atol=1e-6)
    assert [h["step"] for h in resumed.history] == [6, 10, 12]  # the 6-step run logged its end
    assert load_checkpoint(tmp_path / "b_at_6").step == 6


def test_cosine_lr_decays_over_the_run_and_a_resumed_run_continues_the_curve(
    labelled, vision, text, tmp_path
):
    from kisa_lerobot.model.lr_schedule import lr_factor

    def config(steps, out="c", **kw):
        return small_train_config(
            labelled[3], tmp_path / out, tmp_path / "cache", steps=steps, lr_schedule="cosine", **kw
        )

    def last_lr():
        return load_checkpoint(tmp_path / "c", with_optimizer=True).optimizer_state["param_groups"][0]["lr"]

    run_training(config(6), vision, text)
    assert last_lr() == pytest.approx(3e-3 * lr_factor("cosine", 5, 6))  # the last of 6 decayed steps
    run_training(config(12, resume=True), vision, text)
    assert last_lr() == pytest.approx(3e-3 * lr_factor("cosine", 11, 12))
    assert last_lr() < 3e-3 * 0.02
    assert lr_factor("cosine", 0, 12) == 1.0 and lr_factor("cosine", 6, 12) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="lr_schedule='linear'"):
        run_training(
            replace(config(2, "d"), loop=replace(config(2).loop, lr_schedule="linear")), vision, text
        )


def test_motion_input_trains_and_round_trips(labelled, vision, text, tmp_path):
    """``motion=true`` (x_i - x_{i-1} fed beside x_i) is recorded in the checkpoint and rebuilt."""
    cfg = small_train_config(labelled[3], tmp_path / "m", tmp_path / "cache", steps=8, motion=True)
    result = run_training(cfg, vision, text)
    loaded = load_checkpoint(tmp_path / "m")
    assert loaded.temporal.motion and loaded.temporal.input_dim == 1280
    assert result.module.input_proj.in_features == 2 * 1280
    x = torch.randn(1, 19, loaded.temporal.input_dim, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        assert torch.equal(loaded.build_module()(x), result.module.eval()(x))


def test_a_checkpoint_written_before_motion_existed_loads_without_it(trained, tmp_path):
    ckpt_dir, result, _ = trained
    old = tmp_path / "old"
    shutil.copytree(ckpt_dir, old)
    doc = json.loads((old / CONFIG_FILE).read_text())
    del doc["temporal"]["motion"]
    (old / CONFIG_FILE).write_text(json.dumps(doc))
    loaded = load_checkpoint(old)
    assert not loaded.temporal.motion
    x = torch.randn(1, 11, loaded.temporal.input_dim, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        assert torch.equal(loaded.build_module()(x), result.module.eval()(x))


def test_kisa_train_defaults_are_the_library_wide_annotator(labelled, tmp_path):
    """``kisa-train`` with no settings but the data's: the robot state, the motion input, the loss
    without history negatives, early stopping, the offline refiner, one augmented view, and a nested
    flag that keeps the other defaults."""
    from kisa_lerobot.commands import train
    from kisa_lerobot.model.losses import library_wide_loss

    out = tmp_path / "ckpt"
    train.main(
        [
            f"--dataset_root={labelled[3]}",
            "--camera_key=observation.images.top",  # the synthetic data's one camera
            "--image_size=64",
            f"--output_dir={out}",
            f"--cache_dir={tmp_path / 'cache'}",
            "--loop.steps=6",
            "--loop.val_every=2",
            "--loop.progress=false",
            "--refiner.steps=4",
            "--refiner.val_every=2",
            "--device=cpu",
        ]
    )
    ckpt = load_checkpoint(out)
    assert ckpt.has_refiner and (out / "refiner.safetensors").is_file()
    refiner = ckpt.refiner["temporal"]
    assert not refiner["causal"] and refiner["state_dim"] == 4 and refiner["width"] == 128
    assert refiner["text_dim"] == len(ckpt.library) + 1  # a logit per skill and the keyframe logit
    assert ckpt.state_keys == "observation.state" and ckpt.temporal.state_dim == 4
    assert ckpt.temporal.motion and ckpt.temporal.width == 128
    assert ckpt.loss == library_wide_loss()
    assert ckpt.train["patience"] == 5 and ckpt.train["lr"] == 1e-3 and ckpt.train["batch_size"] == 16
    assert ckpt.train["augment"]["views"] == 1  # one augmented view of every training episode
